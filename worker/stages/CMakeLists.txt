# The stage registry and the stage-exec side of the worker: maps a task directory to a stage.
if(TARGET citymesh_api)
  add_citymesh_library(citymesh_worker_stages
    SOURCES job_options.cc registry.cc sfm_stages.cc dense_stages.cc texture_stage.cc stage_io.cc stage_exec.cc
        evaluate_stage.cc preprocess_stages.cc
    DEPS citymesh_preprocess citymesh_worker_core citymesh_validate citymesh_sfm_features citymesh_sfm_matching citymesh_sfm_reconstruct citymesh_dense_stereo citymesh_dense_fuse citymesh_mesh citymesh_texture citymesh_export citymesh_evaluate_report citymesh_worker_testing citymesh_api
         absl::status absl::statusor absl::strings)
  add_citymesh_test(worker stages SOURCES stages_test.cc DEPS citymesh_worker_stages)
  add_citymesh_test(worker job_options SOURCES job_options_test.cc DEPS citymesh_worker_stages)
endif()
