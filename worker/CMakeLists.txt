# citymesh-worker and the stage libraries (DESIGN.md §2-3), one library per folder.
add_subdirectory(core)
add_subdirectory(testing)
add_subdirectory(validate)
add_subdirectory(sfm)
add_subdirectory(dense)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/mesh/CMakeLists.txt)
  add_subdirectory(mesh)
endif()
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/export/CMakeLists.txt)
  add_subdirectory(export)
endif()
add_subdirectory(texture)
add_subdirectory(preprocess)
add_subdirectory(evaluate)
add_subdirectory(stages)
add_subdirectory(service)

if(TARGET citymesh_api)
  add_citymesh_executable(citymesh-worker
    SOURCES main.cc
    DEPS citymesh_worker_service citymesh_worker_stages CLI11::CLI11 spdlog::spdlog)
endif()
