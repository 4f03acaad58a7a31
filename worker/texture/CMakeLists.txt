# The texture stage (DESIGN.md §3, issue [E] item 1): per-face view choice with Embree
# visibility, Potts smoothing, seam levelling, atlases; written as OBJ + JPEG atlases through
# the export library's WriteObj.
if(TARGET citymesh_dense_stereo AND TARGET citymesh_export)
  citymesh_require_embree()
  citymesh_require_opencv()
  add_citymesh_library(citymesh_texture
    SOURCES texture.cc select.cc atlas.cc visibility.cc
    DEPS citymesh_dense_cloud citymesh_dense_stereo citymesh_export citymesh_sfm_model
         citymesh_sfm_adjust citymesh_api citymesh_worker_core absl::status absl::statusor
         nlohmann_json::nlohmann_json Eigen3::Eigen opencv_core
    PRIVATE_DEPS embree opencv_imgproc opencv_imgcodecs TBB::tbb absl::strings)
  target_include_directories(citymesh_texture SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})

  add_citymesh_test(texture texture SOURCES texture_test.cc TIMEOUT 120
    DEPS citymesh_texture opencv_core opencv_imgproc opencv_imgcodecs)
endif()
