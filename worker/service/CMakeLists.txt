# The worker service: lease loop, task executor (downloads, stage child process, uploads) and
# the HTTP implementation of the worker endpoints.
if(TARGET citymesh_api)
  add_citymesh_library(citymesh_worker_service
    SOURCES child_process.cc lease_loop.cc log.cc task_executor.cc worker_api.cc
    DEPS citymesh_worker_core citymesh_api spdlog::spdlog absl::status absl::statusor
         absl::strings nlohmann_json::nlohmann_json Threads::Threads)

  add_citymesh_test(worker child_process SOURCES child_process_test.cc
    DEPS citymesh_worker_service)
  # Runs real stage processes of the citymesh-worker binary against an in-process fake server.
  add_citymesh_test(worker task_executor SOURCES task_executor_test.cc
    DEPS citymesh_worker_service citymesh_api)
  add_dependencies(worker_task_executor_test citymesh-worker)
endif()
