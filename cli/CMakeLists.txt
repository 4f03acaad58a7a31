# citymesh: the command-line client (DESIGN.md §2). Logic lives in citymesh_cli so tests reach it.
add_citymesh_library(citymesh_cli_plan
  SOURCES upload_plan.cc
  DEPS)
add_citymesh_test(cli upload_plan SOURCES upload_plan_test.cc DEPS citymesh_cli_plan)

if(TARGET citymesh_api)
  add_citymesh_library(citymesh_cli
    SOURCES commands.cc process.cc progress_bar.cc evaluate_command.cc compare_command.cc
    DEPS citymesh_cli_plan citymesh_api citymesh_evaluate_report CLI11::CLI11 absl::status absl::statusor absl::strings
         absl::str_format nlohmann_json::nlohmann_json Threads::Threads)
  add_citymesh_executable(citymesh SOURCES main.cc DEPS citymesh_cli)

  add_citymesh_test(cli progress_bar SOURCES progress_bar_test.cc DEPS citymesh_cli)
  add_citymesh_test(cli commands SOURCES commands_test.cc DEPS citymesh_cli)
endif()

if(TARGET citymesh_api)
  # SubmitBlock against an in-test Boost.Beast server with injected faults.
  add_citymesh_test(cli submit SOURCES submit_test.cc DEPS citymesh_cli Boost::headers)
endif()
