# Benchmark helpers (the benchmarks themselves are scripts run by `make bench`, tests/bench/run.sh).
if(TARGET citymesh_evaluate AND TARGET citymesh_api)
  add_citymesh_executable(citymesh-sfm-score
    SOURCES sfm_score.cc DEPS citymesh_evaluate citymesh_api CLI11::CLI11)
endif()
if(TARGET citymesh_evaluate_surface)
  add_citymesh_executable(citymesh-dense-score
    SOURCES dense_score.cc DEPS citymesh_evaluate_surface citymesh_dense_cloud CLI11::CLI11)
endif()
