# The features stage: SIFT / RootSIFT per image outside the masks.
if(TARGET citymesh_sfm_model)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_sfm_features
    SOURCES features.cc
    DEPS citymesh_sfm_model citymesh_api citymesh_worker_core absl::status absl::statusor
         absl::strings nlohmann_json::nlohmann_json opencv_core
    PRIVATE_DEPS opencv_imgproc opencv_imgcodecs opencv_features2d TBB::tbb)
  target_include_directories(citymesh_sfm_features SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  add_citymesh_test(sfm features SOURCES features_test.cc TIMEOUT 120
    DEPS citymesh_sfm_features opencv_core opencv_imgproc opencv_imgcodecs)
  target_include_directories(sfm_features_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
