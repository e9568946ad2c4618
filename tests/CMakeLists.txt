# Unit tests (gtest, one executable per module), benchmarks (Google Benchmark, built but run by
# hand: speed is measured there, never asserted in a test) and the libFuzzer targets.

set(SHARDCAST_SCENES_DIR "${SHARDCAST_SHARED_DIR}/scenes")

if(SHARDCAST_TESTS)
  find_package(GTest CONFIG REQUIRED)
  include(GoogleTest)

  # shardcast_test(NAME SOURCES...): a gtest executable registered with ctest, test by test.
  function(shardcast_test name)
    add_executable(${name} ${ARGN})
    target_link_libraries(${name} PRIVATE shardcast::scene GTest::gtest GTest::gmock
                                          GTest::gtest_main)
    target_compile_definitions(${name} PRIVATE
      SHARDCAST_SCENES_DIR="${SHARDCAST_SCENES_DIR}")
    shardcast_target_defaults(${name})
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
  endfunction()

  add_subdirectory(scene)
  add_subdirectory(gpu)
  add_subdirectory(worker)
  if(SHARDCAST_SERVICE)
    add_subdirectory(cluster)
    add_subdirectory(service)
    add_subdirectory(view)
  endif()
  if(SHARDCAST_REPORT)
    add_subdirectory(report)
  endif()
endif()

if(SHARDCAST_BENCHMARKS)
  find_package(benchmark CONFIG REQUIRED)
  add_subdirectory(bench)
endif()

if(SHARDCAST_FUZZ)
  add_subdirectory(fuzz)
endif()
