# Helpers that give every folder the same shape:
#   add_citymesh_library(NAME SOURCES a.cc b.cc DEPS lib...)   one static library per folder
#   add_citymesh_executable(NAME SOURCES main.cc DEPS lib...)   a binary in build/bin
#   add_citymesh_test(MODULE NAME SOURCES x_test.cc DEPS lib... [TIMEOUT s] [LABELS l...])
#       ctest name MODULE/NAME, binary build/bin/MODULE_NAME_test, GoogleTest main linked
#   citymesh_embed_files(TARGET NAME FUNCTION ns::Fn FILES f...)  files as string_views
# Sources include each other from the repository root: #include "api/block.h".

function(citymesh_target_defaults target)
  target_include_directories(${target} PUBLIC ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR}/generated)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wno-unused-parameter)
  if(CITYMESH_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  if(CITYMESH_SANITIZE)
    target_compile_options(${target} PUBLIC -fsanitize=address,undefined -fno-omit-frame-pointer)
    target_link_options(${target} PUBLIC -fsanitize=address,undefined)
  endif()
endfunction()

function(add_citymesh_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  citymesh_target_defaults(${name})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
endfunction()

function(add_citymesh_executable name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  citymesh_target_defaults(${name})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS})
endfunction()

function(add_citymesh_test module name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;DEPS;LABELS" ${ARGN})
  set(exe ${module}_${name}_test)
  add_executable(${exe} ${ARG_SOURCES})
  citymesh_target_defaults(${exe})
  target_link_libraries(${exe} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main GTest::gmock)
  # Tests find the tree through the environment below, not compile definitions: an absolute
  # path in the command line would make every test object a ccache miss in another clone.
  add_test(NAME ${module}/${name} COMMAND ${exe})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 300)
  endif()
  # Label `unit`: every C++ test made here, the set `make test-asan` runs under the sanitizers.
  set_tests_properties(${module}/${name} PROPERTIES TIMEOUT ${ARG_TIMEOUT}
    LABELS "${module};unit;${ARG_LABELS}"
    ENVIRONMENT "CITYMESH_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};CITYMESH_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()

# Embeds text files (SQL migrations, JSON Schemas) into a library so binaries need no data files.
# Generates FUNCTION(): a std::vector<std::pair<std::string_view name, std::string_view text>>
# in file order, where name is the file name relative to BASE_DIR.
function(citymesh_embed_files target)
  cmake_parse_arguments(ARG "" "FUNCTION;BASE_DIR;HEADER" "FILES" ${ARGN})
  set(out ${PROJECT_BINARY_DIR}/generated/${target}_embedded.cc)
  set(abs_files)
  foreach(f ${ARG_FILES})
    get_filename_component(af ${f} ABSOLUTE)
    list(APPEND abs_files ${af})
  endforeach()
  add_custom_command(OUTPUT ${out}
    COMMAND ${CMAKE_COMMAND} -DOUT=${out} -DFUNCTION=${ARG_FUNCTION} -DHEADER=${ARG_HEADER}
            -DBASE_DIR=${ARG_BASE_DIR} "-DFILES=${abs_files}"
            -P ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
    DEPENDS ${abs_files} ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
    COMMENT "Embedding ${target} files"
    VERBATIM)  # keeps the ;-separated file list one argument
  target_sources(${target} PRIVATE ${out})
endfunction()
