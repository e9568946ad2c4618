# shardcast-bench report --quick end to end (real mpiexec clusters, through the client).
shardcast_test(report_test FRONT_END COST 40 report_test.cpp)
target_compile_definitions(report_test PRIVATE SHARDCAST_BENCH="$<TARGET_FILE:shardcast-bench>")
add_dependencies(report_test shardcast-bench)
