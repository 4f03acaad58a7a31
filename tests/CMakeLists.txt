# Cross-process and end-to-end tests, the simulator and benchmarks (DESIGN.md §2).
foreach(dir sim integration e2e bench fuzz web cluster)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
