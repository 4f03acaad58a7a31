# The sfm stage: aerial, terrestrial, cross-platform and joint adjustment (reconstruct.h).
if(TARGET citymesh_sfm_adjust AND TARGET citymesh_sfm_cross)
  add_citymesh_library(citymesh_sfm_reconstruct
    SOURCES aerial_surface.cc align.cc reconstruct.cc
    DEPS citymesh_sfm_adjust citymesh_sfm_cross citymesh_sfm_model citymesh_dense_stereo citymesh_dense_cloud citymesh_api
         citymesh_worker_core absl::status absl::statusor absl::strings Eigen3::Eigen
         nlohmann_json::nlohmann_json)
  add_citymesh_test(sfm align SOURCES align_test.cc DEPS citymesh_sfm_reconstruct)
  add_citymesh_test(sfm aerial_surface SOURCES aerial_surface_test.cc TIMEOUT 120
    DEPS citymesh_sfm_reconstruct opencv_core opencv_imgcodecs)
endif()
