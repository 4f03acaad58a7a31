# The match stage: pair selection from the initial EO and intra-platform matching.
if(TARGET citymesh_sfm_model)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_sfm_matching
    SOURCES pairs.cc match_pair.cc match.cc
    DEPS citymesh_sfm_model citymesh_api citymesh_worker_core absl::status absl::statusor
         absl::strings nlohmann_json::nlohmann_json Eigen3::Eigen
    PRIVATE_DEPS opencv_core opencv_calib3d TBB::tbb)
  target_include_directories(citymesh_sfm_matching SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  # 11 s in the normal build; with ASan + UBSan 64 s in one CI run and over 120 s in the next.
  add_citymesh_test(sfm matching SOURCES matching_test.cc TIMEOUT 300
    DEPS citymesh_sfm_matching citymesh_sfm_features opencv_core opencv_imgproc opencv_imgcodecs)
  target_include_directories(sfm_matching_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  # Development probe (not a test): runs features + match on a block and scores against truth.
  add_citymesh_executable(sfm-match-probe SOURCES match_probe.cc
    DEPS citymesh_sfm_matching citymesh_sfm_features opencv_core opencv_imgcodecs CLI11::CLI11)
  target_include_directories(sfm-match-probe SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
