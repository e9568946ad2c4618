# The viewer: its camera control (unit tests) and the window end to end under Xvfb.
shardcast_test(orbit_control_test ONE_PROCESS FRONT_END orbit_control_test.cpp)
target_link_libraries(orbit_control_test PRIVATE shardcast::view_control)

if(NOT SHARDCAST_VIEWER)
  return()
endif()
# shardcast-view under Xvfb against a localhost cluster, driven by xdotool (both from Debian:
# xvfb, xdotool).
shardcast_test(viewer_xvfb_test FRONT_END COST 15 viewer_xvfb_test.cpp)
target_link_libraries(viewer_xvfb_test PRIVATE shardcast::image nlohmann_json::nlohmann_json
                                               fmt::fmt)
target_compile_definitions(viewer_xvfb_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_VIEW="$<TARGET_FILE:shardcast-view>"
  SHARDCAST_VIEW_LSAN_SUPPRESSIONS="${CMAKE_CURRENT_SOURCE_DIR}/lsan_viewer.supp")
add_dependencies(viewer_xvfb_test shardcast-server shardcast-worker shardcast-view)
