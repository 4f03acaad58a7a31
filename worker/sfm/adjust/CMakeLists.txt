# Tracks, triangulation, Ceres bundle adjustment, georeferencing and the COLMAP text model
# (the adjustment half of the sfm stage, issue 4 items 5-8).
if(TARGET citymesh_sfm_model)
  citymesh_require_ceres()
  add_citymesh_library(citymesh_sfm_adjust
    SOURCES reconstruction.cc tracks.cc triangulation.cc bundle_adjustment.cc georeference.cc
            colmap_model.cc
    DEPS citymesh_sfm_model citymesh_api citymesh_worker_core absl::status absl::statusor
         absl::strings Eigen3::Eigen nlohmann_json::nlohmann_json
    PRIVATE_DEPS Ceres::ceres)
endif()

if(TARGET citymesh_sfm_adjust)
  # Synthetic blocks with ground truth, for the tests and the timing run only.
  add_citymesh_library(citymesh_sfm_adjust_testing
    SOURCES synthetic_scene.cc
    DEPS citymesh_sfm_adjust)
  add_citymesh_test(sfm bundle_adjustment SOURCES bundle_adjustment_test.cc
    DEPS citymesh_sfm_adjust_testing TIMEOUT 120)
endif()
if(TARGET citymesh_sfm_adjust_testing)
  foreach(name tracks triangulation georeference colmap_model)
    add_citymesh_test(sfm ${name} SOURCES ${name}_test.cc DEPS citymesh_sfm_adjust_testing
      TIMEOUT 120)
  endforeach()
endif()
