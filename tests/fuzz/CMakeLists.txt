# libFuzzer target for the PLY reader. Registered with ctest as a bounded run (60 s) seeded with
# the shared scenes, under the ASan+UBSan build the test command uses.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "SHARDCAST_FUZZ needs clang (libFuzzer)")
endif()
# The reader is compiled into the fuzzer, instrumented for coverage with it (without that
# libFuzzer sees only the harness and cannot steer into the reader); the rest of the scene
# library, which every other test links, stays uninstrumented. The objects here come before the
# library, so its copies of the reader are never linked.
add_executable(ply_fuzz ply_fuzz.cpp ${PROJECT_SOURCE_DIR}/scene/ply_reader.cpp
                        ${PROJECT_SOURCE_DIR}/scene/ply_header.cpp)
target_link_libraries(ply_fuzz PRIVATE shardcast::scene fmt::fmt)
target_compile_options(ply_fuzz PRIVATE -fsanitize=fuzzer)
target_link_options(ply_fuzz PRIVATE -fsanitize=fuzzer)
shardcast_target_defaults(ply_fuzz)

set(SHARDCAST_FUZZ_SECONDS 60 CACHE STRING "How long the ctest fuzz run lasts")
add_test(NAME ply_fuzz_bounded
  COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=1
    $<TARGET_FILE:ply_fuzz> -max_total_time=${SHARDCAST_FUZZ_SECONDS} -rss_limit_mb=2048
      -malloc_limit_mb=512 -timeout=10 -max_len=16384 -print_final_stats=1
      ${CMAKE_CURRENT_BINARY_DIR}/corpus ${SHARDCAST_SCENES_DIR} ${SHARDCAST_SCENES_DIR}/bad
      ${SHARDCAST_SCENES_DIR}/hard)
set_tests_properties(ply_fuzz_bounded PROPERTIES TIMEOUT 180 LABELS fuzz COST 60)
file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/corpus)
