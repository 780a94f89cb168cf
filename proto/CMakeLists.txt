# Generated protobuf and gRPC code: its own library target, as gRPC's route_guide example does.
set(PROTO_SRCS
  ${CMAKE_CURRENT_SOURCE_DIR}/bandit/v1/bandit.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/bandit/storage/v1/records.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/bandit/server/v1/server_config.proto)
set(GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${GEN_DIR})

get_target_property(GRPC_CPP_PLUGIN gRPC::grpc_cpp_plugin LOCATION)
set(GEN_SRCS)
foreach(proto ${PROTO_SRCS})
  file(RELATIVE_PATH rel ${CMAKE_CURRENT_SOURCE_DIR} ${proto})
  string(REGEX REPLACE "\\.proto$" "" base ${rel})
  set(outs ${GEN_DIR}/${base}.pb.cc ${GEN_DIR}/${base}.pb.h)
  set(grpc_outs)
  set(grpc_args)
  if(base STREQUAL "bandit/v1/bandit")
    set(grpc_outs ${GEN_DIR}/${base}.grpc.pb.cc ${GEN_DIR}/${base}.grpc.pb.h)
    set(grpc_args --grpc_out=${GEN_DIR} --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN})
  endif()
  add_custom_command(
    OUTPUT ${outs} ${grpc_outs}
    COMMAND protobuf::protoc
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --cpp_out=${GEN_DIR}
      ${grpc_args}
      ${proto}
    DEPENDS ${proto}
    COMMENT "protoc ${rel}")
  list(APPEND GEN_SRCS ${outs} ${grpc_outs})
endforeach()

add_library(bandit_proto STATIC ${GEN_SRCS})
target_include_directories(bandit_proto PUBLIC ${GEN_DIR})
target_link_libraries(bandit_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
# Generated code is not ours to keep warning-clean.
target_compile_options(bandit_proto PRIVATE -w)
