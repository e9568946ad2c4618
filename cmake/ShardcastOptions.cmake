# Compile options every shardcast target shares, as one INTERFACE target to link PRIVATE.
add_library(shardcast_options INTERFACE)
target_compile_options(shardcast_options INTERFACE
  -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion -Wnon-virtual-dtor
  -Wold-style-cast -Woverloaded-virtual)
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  # GCC 12.2 (Debian 12) at -O2 and above folds a double -> float -> double round trip of two
  # adjacent components (the x,y of a dvec3) into nothing in its SLP vectorizer, so rounding
  # positions to float silently keeps them double (seen in round_positions_to_float; the
  # hard-case generator test catches it). Scalar code and loop vectorization are unaffected.
  target_compile_options(shardcast_options INTERFACE -fno-tree-slp-vectorize)
endif()
# Link only the shared libraries a binary really uses: OpenImageIO alone drags in ~280 (codecs,
# OpenCV, ffmpeg), which costs every program that never writes an image 0.5 s at start-up.
target_link_options(shardcast_options INTERFACE -Wl,--as-needed)
# lld links the ASan binaries 6x faster than GNU ld (shardcast-server: 2.2 -> 0.36 s), about
# a tenth of the test command's build.
option(SHARDCAST_LLD "Link with lld (Debian's lld) where the compiler can" ON)
if(SHARDCAST_LLD)
  include(CheckLinkerFlag)
  check_linker_flag(CXX -fuse-ld=lld SHARDCAST_HAVE_LLD)
  if(SHARDCAST_HAVE_LLD)
    target_link_options(shardcast_options INTERFACE -fuse-ld=lld)
  endif()
endif()
if(SHARDCAST_WERROR)
  target_compile_options(shardcast_options INTERFACE -Werror)
endif()
if(SHARDCAST_SANITIZE)
  target_compile_options(shardcast_options INTERFACE
    -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  target_link_options(shardcast_options INTERFACE -fsanitize=address,undefined)
endif()

# Third-party headers are SYSTEM so their warnings never fail our -Werror build.
function(shardcast_target_defaults target)
  target_link_libraries(${target} PRIVATE shardcast_options)
endfunction()

# shardcast_front_end(TARGET): TARGET's own sources are a front end whose run time is nothing
# beside that of the code it calls and the processes it starts: a program's argument parsing
# and output, the shared camera flags, the RPC layers (the generated proto code, the wire's
# conversions, the service, the client's connection), the master's control of its workers,
# and the tests whose cases drive those (tests/CMakeLists.txt, FRONT_END). The sanitizer build
# compiles them at -O0, the sanitizers still on: -O2 under ASan costs such a file three times
# the compile (server/main.cpp, with CLI11 and gRPC: 54.6 s against 18.8 s), and these files
# were two thirds of the test command's compile. What makes frames stays at the preset's -O2: the
# scene, GPU and worker libraries, the worker program, and the unit tests that compute.
function(shardcast_front_end target)
  if(SHARDCAST_SANITIZE)
    target_compile_options(${target} PRIVATE -O0)
  endif()
endfunction()

# shardcast_embed_file(TARGET INPUT NAMESPACE SYMBOL): compiles INPUT's bytes into TARGET as the
# function `std::span<const std::byte> NAMESPACE::SYMBOL()`, regenerated when INPUT changes.
function(shardcast_embed_file target input namespace symbol)
  get_filename_component(input_path "${input}" ABSOLUTE)
  set(output "${CMAKE_CURRENT_BINARY_DIR}/embedded/${symbol}.cpp")
  add_custom_command(
    OUTPUT "${output}"
    COMMAND ${CMAKE_COMMAND} -DINPUT=${input_path} -DOUTPUT=${output}
            -DNAMESPACE=${namespace} -DSYMBOL=${symbol}
            -P ${PROJECT_SOURCE_DIR}/cmake/EmbedFile.cmake
    DEPENDS "${input_path}" ${PROJECT_SOURCE_DIR}/cmake/EmbedFile.cmake
    COMMENT "Embedding ${input}"
    VERBATIM)
  target_sources(${target} PRIVATE "${output}")
endfunction()
