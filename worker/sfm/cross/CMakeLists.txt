# Aerial ↔ terrestrial matching guided by the aerial surface (DESIGN.md §3 stage sfm, paper §2.3).
if(TARGET citymesh_sfm_model)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_sfm_cross
    SOURCES cross.cc dsm.cc ncc_peak.cc
    DEPS citymesh_sfm_model citymesh_api citymesh_worker_core absl::status absl::statusor
         absl::strings Eigen3::Eigen nlohmann_json::nlohmann_json
    PRIVATE_DEPS opencv_core opencv_imgproc opencv_imgcodecs opencv_features2d opencv_calib3d)
  target_include_directories(citymesh_sfm_cross SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  add_citymesh_test(sfm cross SOURCES cross_test.cc ncc_peak_test.cc TIMEOUT 120
    DEPS citymesh_sfm_cross opencv_core opencv_imgproc opencv_imgcodecs)
  target_include_directories(sfm_cross_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

  # Development probe on a simulated block with truth (not run by ctest: needs /work/blocks).
  citymesh_require_embree()
  add_citymesh_executable(sfm-cross-probe SOURCES cross_probe.cc
    DEPS citymesh_sfm_cross citymesh_api CLI11::CLI11 embree opencv_core opencv_imgcodecs
         opencv_features2d)
  target_include_directories(sfm-cross-probe SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
endif()
