# Cluster tests (issue 11): workers placed by a real Slurm cluster started on localhost
# (cluster/slurm), and the Kubernetes manifests of deploy/k8s checked against the Kubernetes
# JSON schemas and against a real server (deploy/k8s_manifests).
find_package(Python3 REQUIRED COMPONENTS Interpreter)

set(cluster_env
  "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR};CITYMESH_E2E_DIR=${CMAKE_BINARY_DIR}/e2e;PYTHONDONTWRITEBYTECODE=1")

add_test(NAME cluster/slurm
         COMMAND ${Python3_EXECUTABLE} -m unittest -v test_slurm
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
# RUN_SERIAL: it starts its own slurmctld/slurmd and workers that take the machine's CPUs.
set_tests_properties(cluster/slurm PROPERTIES TIMEOUT 600 LABELS cluster RUN_SERIAL TRUE
  FIXTURES_REQUIRED tiny_block ENVIRONMENT "${cluster_env}")

add_test(NAME deploy/k8s_manifests
         COMMAND ${Python3_EXECUTABLE} -m unittest -v test_k8s_manifests
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(deploy/k8s_manifests PROPERTIES TIMEOUT 300 LABELS deploy
  ENVIRONMENT "${cluster_env}")

add_test(NAME cluster/netns
         COMMAND ${Python3_EXECUTABLE} -m unittest -v test_netns
         WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
set_tests_properties(cluster/netns PROPERTIES TIMEOUT 600 LABELS cluster RUN_SERIAL TRUE
  FIXTURES_REQUIRED tiny_block ENVIRONMENT "${cluster_env}")
