# The libraries below use neither MPI nor GL: the master, the service and the clients carry
# their values too.
#
# shardcast_balance: the load balance (balance.h): which workers hold which cells (replicas
# within the budget), each frame's split of a cell's rays among its holders, and the cost model
# the split learns; and balance judged by counted work (counted_work.h).
add_library(shardcast_balance balance.cpp counted_work.cpp)
add_library(shardcast::balance ALIAS shardcast_balance)
target_include_directories(shardcast_balance PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_balance PUBLIC shardcast::scene glm::glm)
shardcast_target_defaults(shardcast_balance)

# shardcast_worker_messages: what the master and the workers say to each other and its codec
# (messages.h, the ray-id batches of ray_ids.h, the cast strategy of strategy.h).
add_library(shardcast_worker_messages messages.cpp ray_ids.cpp strategy.cpp)
add_library(shardcast::worker_messages ALIAS shardcast_worker_messages)
target_include_directories(shardcast_worker_messages PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_worker_messages
  PUBLIC shardcast::balance shardcast::gpu_plan shardcast::scene absl::status absl::statusor
         glm::glm
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_worker_messages)

# shardcast_composite: the master's composite of the finished pixels the workers send
# (composite.h), for ray passing and sort-last.
add_library(shardcast_composite composite.cpp)
add_library(shardcast::composite ALIAS shardcast_composite)
target_include_directories(shardcast_composite PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_composite PUBLIC shardcast::worker_messages PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_composite)

# shardcast_worker: a worker's part of a cluster frame on its GPU renderer (cell_frame.h,
# part_frame.h). No MPI: the MPI ranks drive it, and the tests run a whole cluster in one
# process.
add_library(shardcast_worker cell_frame.cpp part_frame.cpp)
add_library(shardcast::worker ALIAS shardcast_worker)
target_link_libraries(shardcast_worker
  PUBLIC shardcast::worker_messages shardcast::gpu shardcast::scene
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_worker)

# shardcast_transport: the messages between ranks over MPI, every wait bounded. No GL: the master links it.
find_package(MPI REQUIRED COMPONENTS CXX)
add_library(shardcast_transport transport.cpp liveness.cpp)
add_library(shardcast::transport ALIAS shardcast_transport)
target_include_directories(shardcast_transport PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_transport PUBLIC MPI::MPI_CXX absl::status absl::statusor
                                          PRIVATE fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_transport)

# shardcast-worker: a worker rank's life (worker_rank.h).
add_executable(shardcast-worker worker_main.cpp worker_rank.cpp)
target_link_libraries(shardcast-worker PRIVATE shardcast::worker shardcast::transport
                                               spdlog::spdlog fmt::fmt)
shardcast_target_defaults(shardcast-worker)
install(TARGETS shardcast-worker)
