# The validate stage: manifest, files, images, masks, GCPs and reference cloud of a survey block.
if(TARGET citymesh_api)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_validate
    SOURCES validate.cc
    DEPS citymesh_api citymesh_worker_core absl::status absl::statusor absl::strings
         nlohmann_json::nlohmann_json
    PRIVATE_DEPS opencv_core opencv_imgcodecs TBB::tbb)
  target_include_directories(citymesh_validate SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  add_citymesh_test(worker validate SOURCES validate_test.cc
    DEPS citymesh_validate citymesh_api opencv_core opencv_imgcodecs)
  target_include_directories(worker_validate_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
