# shardcast-view: the interactive remote viewer (a GLFW window on GLX, fed by an Interact
# stream). The camera control is a library of its own, without GL, for its unit tests.
add_library(shardcast_view_control orbit_control.cpp)
add_library(shardcast::view_control ALIAS shardcast_view_control)
target_include_directories(shardcast_view_control PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_view_control PUBLIC shardcast::scene glm::glm)
shardcast_target_defaults(shardcast_view_control)

if(NOT SHARDCAST_VIEWER)
  return()
endif()
# An on-screen window: GLX (the top level asks only for libOpenGL and EGL, the headless
# workers' needs). OpenGL::GL is GLVND's libOpenGL plus libGLX, which GLFW's X11 backend uses.
find_package(OpenGL REQUIRED COMPONENTS OpenGL GLX)
find_package(glfw3 3.3 CONFIG REQUIRED)

add_executable(shardcast-view viewer_main.cpp session.cpp)
target_link_libraries(shardcast-view PRIVATE
  shardcast::view_control shardcast::client shardcast::wire shardcast::image
  glfw OpenGL::GL spdlog::spdlog fmt::fmt CLI11::CLI11 nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-view)
shardcast_front_end(shardcast-view)
install(TARGETS shardcast-view)
