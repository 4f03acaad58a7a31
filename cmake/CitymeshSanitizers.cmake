# Sanitizer builds (issue 10 item 3). Two switches, both off in the normal build:
#   CITYMESH_SANITIZE=ON  AddressSanitizer + UndefinedBehaviorSanitizer for citymesh's own code
#                         (citymesh_target_defaults adds -fsanitize=address,undefined); here the
#                         UBSan reports are made fatal, so a report fails the test instead of only
#                         printing (make test-asan, build-asan/).
#   CITYMESH_FUZZ=ON      clang only: every citymesh object is instrumented for libFuzzer coverage
#                         plus ASan + UBSan, and tests/fuzz/ links its targets with libFuzzer's
#                         main instead of the corpus replay main (make bench, build-fuzz/).
# Debian's libraries stay uninstrumented: ASan still catches our bad accesses into their memory,
# and the fuzzers explore our code, which is what takes hostile input first.
option(CITYMESH_FUZZ "Build tests/fuzz with clang's libFuzzer, ASan and UBSan" OFF)

if(CITYMESH_SANITIZE OR CITYMESH_FUZZ)
  # Without this UBSan prints and carries on, and the test passes.
  add_compile_options(-fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fno-sanitize-recover=undefined)
  # GCC 12's manual: "sanitizers tend to increase the rate of false positive warnings, most
  # notably those around -Wmaybe-uninitialized" — they do here, inside libstdc++'s <regex> and
  # <functional> (api/schemas.cc), so with -Werror that one warning stays a warning.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-error=maybe-uninitialized)
  endif()
endif()

if(CITYMESH_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "CITYMESH_FUZZ needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14 "
                        "-DCMAKE_C_COMPILER=clang-14), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
