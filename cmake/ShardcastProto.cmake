# shardcast_grpc_library(TARGET ROOT PROTO...): a library of the C++ messages and gRPC stubs that
# protoc and gRPC's C++ plugin generate from the .proto files (paths relative to ROOT, which is
# also their import root). Generated headers are SYSTEM includes, so our warnings skip them.
function(shardcast_grpc_library target root)
  set(generated)
  foreach(proto IN LISTS ARGN)
    string(REGEX REPLACE "\\.proto$" "" stem "${proto}")
    set(outputs
      "${CMAKE_CURRENT_BINARY_DIR}/${stem}.pb.cc" "${CMAKE_CURRENT_BINARY_DIR}/${stem}.pb.h"
      "${CMAKE_CURRENT_BINARY_DIR}/${stem}.grpc.pb.cc"
      "${CMAKE_CURRENT_BINARY_DIR}/${stem}.grpc.pb.h")
    add_custom_command(
      OUTPUT ${outputs}
      COMMAND protobuf::protoc
        --proto_path=${root}
        --cpp_out=${CMAKE_CURRENT_BINARY_DIR}
        --grpc_out=${CMAKE_CURRENT_BINARY_DIR}
        --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
        ${proto}
      DEPENDS "${root}/${proto}" protobuf::protoc gRPC::grpc_cpp_plugin
      WORKING_DIRECTORY "${root}"
      COMMENT "protoc ${proto}"
      VERBATIM)
    list(APPEND generated ${outputs})
  endforeach()
  add_library(${target} ${generated})
  target_include_directories(${target} SYSTEM PUBLIC "${CMAKE_CURRENT_BINARY_DIR}")
  target_link_libraries(${target} PUBLIC gRPC::grpc++ protobuf::libprotobuf)
  shardcast_front_end(${target})
endfunction()
