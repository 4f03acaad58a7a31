# Shared by every stage and the worker: progress reporting, the Task, the task directory and the
# stage interface.
add_citymesh_library(citymesh_worker_core
  SOURCES progress.cc stage.cc task.cc task_dir.cc
  DEPS absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)

add_citymesh_test(worker core SOURCES core_test.cc DEPS citymesh_worker_core)
