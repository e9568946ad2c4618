shardcast_test(ray_ids_test ONE_PROCESS ray_ids_test.cpp)
target_link_libraries(ray_ids_test PRIVATE shardcast::worker_messages)

shardcast_test(messages_test ONE_PROCESS FRONT_END messages_test.cpp)
target_link_libraries(messages_test PRIVATE shardcast::worker_messages)

shardcast_test(cell_frame_test COST 30 cell_frame_test.cpp)
target_link_libraries(cell_frame_test PRIVATE shardcast::worker shardcast::composite)

shardcast_test(balance_test ONE_PROCESS FRONT_END balance_test.cpp)
target_link_libraries(balance_test PRIVATE shardcast::balance shardcast::worker_messages)

shardcast_test(counted_work_test ONE_PROCESS counted_work_test.cpp)
target_link_libraries(counted_work_test PRIVATE shardcast::balance)
