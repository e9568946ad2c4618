# The cluster end to end under a real mpiexec on localhost (MPICH's hydra), on llvmpipe.
shardcast_test(cluster_test FRONT_END COST 30 cluster_test.cpp)
target_link_libraries(cluster_test PRIVATE nlohmann_json::nlohmann_json fmt::fmt)
target_compile_definitions(cluster_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_RENDER="$<TARGET_FILE:shardcast-render>")
add_dependencies(cluster_test shardcast-server shardcast-worker shardcast-render)

# Workers that die or stall under a failover launch (each rank under its own hydra proxy,
# -disable-auto-cleanup): the job goes on on the others, every frame exact.
shardcast_test(failover_test FRONT_END COST 60 failover_test.cpp)
target_link_libraries(failover_test PRIVATE nlohmann_json::nlohmann_json fmt::fmt)
target_compile_definitions(failover_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_CLIENT="$<TARGET_FILE:shardcast>"
  SHARDCAST_RENDER="$<TARGET_FILE:shardcast-render>"
  SHARDCAST_SENDER_PROBE="$<TARGET_FILE:sender_probe>")
add_dependencies(failover_test shardcast-server shardcast-worker shardcast shardcast-render
                 sender_probe)

# A receiver and senders that stream to it, on the ranks' own transport settings, for
# failover_test's kills of senders in the middle of their messages.
add_executable(sender_probe sender_probe.cpp)
target_link_libraries(sender_probe PRIVATE shardcast::transport fmt::fmt)
shardcast_target_defaults(sender_probe)

# Ranks on separate hosts: network namespaces joined by a bridge, ranks talking TCP, launched
# from a hostfile through hydra (skips where namespaces cannot be made); a worker stopped on
# another host under the failover launch, for a batch and a service.
shardcast_test(multi_host_test FRONT_END COST 60 multi_host_test.cpp)
target_link_libraries(multi_host_test PRIVATE nlohmann_json::nlohmann_json fmt::fmt)
target_compile_definitions(multi_host_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_RENDER="$<TARGET_FILE:shardcast-render>"
  SHARDCAST_CLIENT="$<TARGET_FILE:shardcast>"
  SHARDCAST_NETNS_LAUNCHER="${CMAKE_CURRENT_SOURCE_DIR}/netns_launcher.sh")
add_dependencies(multi_host_test shardcast-server shardcast-worker shardcast-render shardcast)
