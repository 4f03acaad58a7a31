# Use ccache when it is installed: CI rebuilds from a fresh clone, and ccache keeps that fast.
find_program(CITYMESH_CCACHE ccache)
if(CITYMESH_CCACHE AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_C_COMPILER_LAUNCHER ${CITYMESH_CCACHE})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CITYMESH_CCACHE})
  message(STATUS "citymesh: compiling through ccache (${CITYMESH_CCACHE})")
endif()
