# shardcast_scene: the CPU-side geometry that the server and the workers share. It knows no GL,
# MPI or gRPC; it reports errors as absl::Status values.
add_library(shardcast_scene
  mesh.cpp
  overlap.cpp
  ply_header.cpp
  ply_reader.cpp
  ply_writer.cpp
  generators.cpp
  bsp.cpp
  ray_routing.cpp
  grid.cpp
  empty_space.cpp
  camera.cpp
  bvh.cpp
  bvh_layout.cpp
  reference_caster.cpp
  frame.cpp
)
add_library(shardcast::scene ALIAS shardcast_scene)
target_include_directories(shardcast_scene PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_scene
  PUBLIC absl::status absl::statusor glm::glm
  PRIVATE spdlog::spdlog fmt::fmt)
shardcast_target_defaults(shardcast_scene)
# The default scene: the public-domain Stanford bunny (decimated, 3,674 triangles; see
# data/README.md), so the main job and the service run with no scene file at hand.
shardcast_embed_file(shardcast_scene data/bunny.ply shardcast::scene::embedded bunny_ply)

add_subdirectory(image)
add_subdirectory(cli)
