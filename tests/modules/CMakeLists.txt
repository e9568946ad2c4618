# The modules' one-way rules, checked on the sources and on what the programs link.
add_test(NAME module_includes
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_includes.sh ${PROJECT_SOURCE_DIR})
add_test(NAME module_includes_catch_a_violation
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_includes.sh --self-test ${PROJECT_SOURCE_DIR})

# The service and the clients link neither MPI nor GL (the viewer's window aside), the server
# no GL, the viewer no MPI.
set(no_mpi_or_gl "libmpi|libGL|libEGL|libOpenGL")
set(service_side $<TARGET_FILE:shardcast> $<TARGET_FILE:service_test>)
if(TARGET shardcast-bench)
  list(APPEND service_side $<TARGET_FILE:shardcast-bench>)
endif()
add_test(NAME module_links_service_and_clients
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_links.sh ${no_mpi_or_gl} ${service_side})
add_test(NAME module_links_server
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_links.sh "libGL|libEGL|libOpenGL"
          $<TARGET_FILE:shardcast-server>)
if(TARGET shardcast-view)
  add_test(NAME module_links_viewer
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_links.sh "libmpi"
            $<TARGET_FILE:shardcast-view>)
endif()

# A cluster's nodes configure without what they do not run: the worker preset asks for neither
# gRPC, Protobuf nor GLFW (a find_package of a disabled package that is REQUIRED fails), the
# headless one not for GLFW.
foreach(preset worker headless)
  add_test(NAME module_${preset}_preset_configures
    COMMAND ${CMAKE_COMMAND} --preset ${preset} -B ${CMAKE_CURRENT_BINARY_DIR}/${preset}
            -DCMAKE_DISABLE_FIND_PACKAGE_glfw3=ON
            $<$<STREQUAL:${preset},worker>:-DCMAKE_DISABLE_FIND_PACKAGE_gRPC=ON>
            $<$<STREQUAL:${preset},worker>:-DCMAKE_DISABLE_FIND_PACKAGE_Protobuf=ON>
    WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
endforeach()
