# The GPU caster's tests run on whatever EGL gives (llvmpipe here). Each binary shares one
# context and one renderer among its tests (a context costs ~75 ms, a kernel's JIT ~120 ms).
shardcast_test(gpu_caster_test COST 20 gpu_caster_test.cpp)
target_link_libraries(gpu_caster_test PRIVATE shardcast::gpu)

shardcast_test(render_cli_test FRONT_END render_cli_test.cpp)
target_link_libraries(render_cli_test PRIVATE shardcast::image nlohmann_json::nlohmann_json)
target_compile_definitions(render_cli_test PRIVATE
  SHARDCAST_RENDER_CLI="$<TARGET_FILE:shardcast-render>")
add_dependencies(render_cli_test shardcast-render)
