# Unit tests (gtest, one executable per module), benchmarks (Google Benchmark, built but run by
# hand: speed is measured there, never asserted in a test) and the libFuzzer targets.

set(SHARDCAST_SCENES_DIR "${SHARDCAST_SHARED_DIR}/scenes")

if(SHARDCAST_TESTS)
  find_package(GTest CONFIG REQUIRED)
  include(GoogleTest)

  # Longer than any limit a test sets its children (at most 600 s): a test that hangs fails
  # with its own message, not ctest's bare timeout.
  set(SHARDCAST_TEST_TIMEOUT 900)

  # shardcast_test(NAME [ONE_PROCESS] [FRONT_END] [COST SECONDS] SOURCES...): a gtest
  # executable registered with ctest, test by test; with ONE_PROCESS as one test (its cases:
  # NAME --gtest_filter=...), for a binary whose cases share what they set up (a cluster they all
  # talk to), or whose cases take less than the sanitizers' start-up of a process each: the unit
  # tests' 192 cases take 62 s as processes of their own, 18.6 s as their 13 binaries. COST,
  # about the seconds of its longest case, has ctest start the long ones first on a machine that
  # has no timings of its own yet, so that none is left running alone at the end. FRONT_END: its
  # own code is a front end (shardcast_front_end): its cases start the programs and read what
  # they write, or call code compiled at -O2 and ran no slower at -O0. The others compute in
  # process and keep -O2: at -O0 the header-only arithmetic they run (GLM, the scene's inline
  # geometry) took empty_space_test from 7 s to 39 s.
  function(shardcast_test name)
    cmake_parse_arguments(PARSE_ARGV 1 arg "ONE_PROCESS;FRONT_END" "COST" "")
    if(NOT arg_COST)
      set(arg_COST 0)
    endif()
    add_executable(${name} ${arg_UNPARSED_ARGUMENTS})
    target_link_libraries(${name} PRIVATE shardcast::scene GTest::gtest GTest::gmock
                                          GTest::gtest_main)
    target_compile_definitions(${name} PRIVATE
      SHARDCAST_SCENES_DIR="${SHARDCAST_SCENES_DIR}")
    shardcast_target_defaults(${name})
    if(arg_FRONT_END)
      shardcast_front_end(${name})
    endif()
    if(arg_ONE_PROCESS)
      add_test(NAME ${name} COMMAND ${name})
      set_tests_properties(${name} PROPERTIES TIMEOUT ${SHARDCAST_TEST_TIMEOUT} COST ${arg_COST})
    else()
      gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
                           PROPERTIES TIMEOUT ${SHARDCAST_TEST_TIMEOUT} COST ${arg_COST})
    endif()
  endfunction()

  add_subdirectory(scene)
  add_subdirectory(gpu)
  add_subdirectory(worker)
  if(SHARDCAST_SERVICE)
    add_subdirectory(cluster)
    add_subdirectory(service)
    add_subdirectory(view)
    add_subdirectory(modules)
  endif()
  if(SHARDCAST_REPORT)
    add_subdirectory(report)
    add_subdirectory(scale)
  endif()
endif()

if(SHARDCAST_BENCHMARKS)
  find_package(benchmark CONFIG REQUIRED)
  add_subdirectory(bench)
endif()

if(SHARDCAST_FUZZ)
  add_subdirectory(fuzz)
endif()
