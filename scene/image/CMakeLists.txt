# shardcast_image: frame files (PNG, OpenEXR with Z and primid) through OpenImageIO. A library of
# its own so that only the programs that write images load OpenImageIO and its ~280 shared
# libraries (0.5 s at every start-up otherwise).
add_library(shardcast_image image_io.cpp image_ops.cpp)
add_library(shardcast::image ALIAS shardcast_image)
target_link_libraries(shardcast_image
  PUBLIC shardcast::scene
  PRIVATE OpenImageIO::OpenImageIO fmt::fmt)
shardcast_target_defaults(shardcast_image)
