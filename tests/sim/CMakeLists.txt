# citymesh-simulate: the survey simulator (issue 3) and its tests.
citymesh_require_embree()
citymesh_require_opencv()
# glTF scenes: Debian ships tinygltf as a shared library; its header wants stb (DESIGN.md §6).
find_package(TinyGLTF REQUIRED)

add_citymesh_library(citymesh_sim
  SOURCES scene.cc materials.cc platforms.cc moving.cc render.cc gnss.cc lidar.cc io.cc
          simulate.cc render_mesh.cc texture.cc gltf.cc external.cc
  DEPS embree ${OpenCV_LIBS} TBB::tbb Eigen3::Eigen nlohmann_json::nlohmann_json OpenSSL::Crypto
       TinyGLTF::TinyGLTF)
target_include_directories(citymesh_sim SYSTEM PRIVATE /usr/include/stb)

add_citymesh_executable(citymesh-simulate SOURCES main.cc DEPS citymesh_sim CLI11::CLI11)

# Each test binary generates `tiny` into its own temporary folder (determinism: twice).
set(sim_test_deps citymesh_sim nlohmann_json::nlohmann_json ${OpenCV_LIBS})
add_citymesh_test(sim block SOURCES block_test.cc DEPS ${sim_test_deps} TIMEOUT 600)
add_citymesh_test(sim determinism SOURCES determinism_test.cc DEPS ${sim_test_deps} TIMEOUT 900)
add_citymesh_test(sim cli SOURCES cli_test.cc DEPS ${sim_test_deps} TIMEOUT 300)
foreach(t block determinism cli)
  add_dependencies(sim_${t}_test citymesh-simulate)
endforeach()
add_citymesh_test(sim presets SOURCES presets_test.cc DEPS citymesh_sim TIMEOUT 300)
add_citymesh_test(sim external SOURCES external_test.cc DEPS ${sim_test_deps} TIMEOUT 600)
add_dependencies(sim_external_test citymesh-simulate)
