# shardcast_gpu_plan: what a frame is cast with and what an upload and its frames take, without
# GL, for the master, the service and the clients (frame_settings.h, upload_plan.h).
add_library(shardcast_gpu_plan frame_settings.cpp upload_plan.cpp)
add_library(shardcast::gpu_plan ALIAS shardcast_gpu_plan)
target_include_directories(shardcast_gpu_plan PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_gpu_plan
  PUBLIC shardcast::scene absl::status absl::statusor glm::glm
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_gpu_plan)

# shardcast_gpu: the GLSL ray caster on a headless EGL context (one worker's renderer). It knows
# no MPI or gRPC. The kernels are compiled into the library (cmake/EmbedFile.cmake), never read
# from disk at run time.
add_library(shardcast_gpu
  log.cpp
  gl.cpp
  egl_context.cpp
  kernels.cpp
  gpu_scene.cpp
  single_pass.cpp
  multi_pass.cpp
  renderer.cpp
)
add_library(shardcast::gpu ALIAS shardcast_gpu)
target_include_directories(shardcast_gpu PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_gpu
  PUBLIC shardcast::gpu_plan shardcast::scene absl::status absl::statusor glm::glm spdlog::spdlog
  PRIVATE OpenGL::OpenGL OpenGL::EGL fmt::fmt)
shardcast_target_defaults(shardcast_gpu)

foreach(kernel
    kernels/layout.h
    kernels/scene_data.glsl
    kernels/ray.glsl
    kernels/walk.glsl
    kernels/bvh.glsl
    kernels/intersect.glsl
    kernels/shade.glsl
    kernels/cast.glsl
    kernels/single_pass.frag
    kernels/compute.comp
    kernels/multi_pass.frag
    kernels/fullscreen.vert
    kernels/coverage.vert
    kernels/coverage.frag)
  get_filename_component(kernel_name "${kernel}" NAME)
  string(REPLACE "." "_" kernel_symbol "${kernel_name}")
  shardcast_embed_file(shardcast_gpu ${kernel} shardcast::gpu::embedded ${kernel_symbol})
endforeach()

add_subdirectory(cli)
