// CITYMESH_UNDER_ASAN is 1 in a build with AddressSanitizer (make test-asan, the fuzz tree): for
// the few tests that cannot run there, which then skip and say why.
#pragma once

#if defined(__SANITIZE_ADDRESS__)  // GCC
#define CITYMESH_UNDER_ASAN 1
#elif defined(__has_feature)  // Clang
#if __has_feature(address_sanitizer)
#define CITYMESH_UNDER_ASAN 1
#endif
#endif
#ifndef CITYMESH_UNDER_ASAN
#define CITYMESH_UNDER_ASAN 0
#endif
