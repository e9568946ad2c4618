shardcast_test(ray_ids_test ray_ids_test.cpp)
target_link_libraries(ray_ids_test PRIVATE shardcast::worker)
