# The cost model past one machine (client/bench/scale_model.h): its arithmetic on hand-made
# cases, its simulated flow of a frame against a real 3-worker batch run, and `shardcast-bench
# scale --validate` on a cameras file.
shardcast_test(scale_model_test FRONT_END COST 40 scale_model_test.cpp)
target_link_libraries(scale_model_test PRIVATE shardcast::scale_model nlohmann_json::nlohmann_json
                                               fmt::fmt)
target_compile_definitions(scale_model_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_BENCH="$<TARGET_FILE:shardcast-bench>")
add_dependencies(scale_model_test shardcast-server shardcast-worker shardcast-bench)
