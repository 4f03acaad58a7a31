# The pre-processing stages (DESIGN.md §3, issue 7): select (planes by RANSAC, image
# selection), equalize (histogram specification as lookup tables), mask (moving objects).
if(TARGET citymesh_dense_stereo)
  citymesh_require_opencv()
  add_citymesh_library(citymesh_preprocess
    SOURCES model.cc planes.cc select.cc equalize.cc mask.cc
    DEPS citymesh_dense_stereo citymesh_dense_cloud citymesh_sfm_model citymesh_sfm_adjust citymesh_api
         citymesh_worker_core absl::status absl::statusor nlohmann_json::nlohmann_json
         Eigen3::Eigen opencv_core
    PRIVATE_DEPS opencv_imgproc opencv_imgcodecs TBB::tbb absl::strings)
  target_include_directories(citymesh_preprocess SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  add_citymesh_test(preprocess preprocess SOURCES preprocess_test.cc TIMEOUT 120
    DEPS citymesh_preprocess citymesh_sfm_features opencv_core opencv_imgproc opencv_imgcodecs)
endif()
