shardcast_test(overlap_test ONE_PROCESS overlap_test.cpp)
shardcast_test(ply_test ONE_PROCESS ply_test.cpp)
shardcast_test(generators_test ONE_PROCESS generators_test.cpp)
shardcast_test(bsp_test ONE_PROCESS FRONT_END bsp_test.cpp)
shardcast_test(ray_routing_test ONE_PROCESS ray_routing_test.cpp)
# The bvh traversal's hierarchy as the kernels read it (scene/bvh_layout.h).
shardcast_test(bvh_layout_test ONE_PROCESS bvh_layout_test.cpp)
shardcast_test(grid_test ONE_PROCESS FRONT_END grid_test.cpp)
shardcast_test(empty_space_test ONE_PROCESS empty_space_test.cpp)
shardcast_test(reference_caster_test ONE_PROCESS reference_caster_test.cpp)
target_link_libraries(reference_caster_test PRIVATE shardcast::image)

shardcast_test(scene_cli_test FRONT_END scene_cli_test.cpp)
target_link_libraries(scene_cli_test PRIVATE shardcast::image nlohmann_json::nlohmann_json)
target_compile_definitions(scene_cli_test PRIVATE
  SHARDCAST_SCENE_CLI="$<TARGET_FILE:shardcast-scene>"
  SHARDCAST_REFERENCE_CLI="$<TARGET_FILE:shardcast-reference>")
add_dependencies(scene_cli_test shardcast-scene shardcast-reference)

shardcast_test(image_test ONE_PROCESS image_test.cpp)
target_link_libraries(image_test PRIVATE shardcast::image)
