# Generated protobuf and gRPC code, one library per concern (as gRPC's route_guide example does):
#   api_proto     bandit/v1/bandit.proto messages (the public API), protobuf only
#   api_grpc      its service stubs, the only proto target that links gRPC
#   storage_proto bandit/storage/v1/records.proto (what storage/ writes; owned by storage)
#   config_proto  bandit/server/v1/server_config.proto (the typed server config)
set(GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${GEN_DIR})
get_target_property(GRPC_CPP_PLUGIN gRPC::grpc_cpp_plugin LOCATION)

# bandit_proto_sources(<out-var> <gen-subdir> <proto> [GRPC]): generated sources of one .proto,
# in a directory of their own so a target sees only the generated headers it links.
function(bandit_proto_sources out sub proto)
  cmake_parse_arguments(ARG "GRPC" "" "" ${ARGN})
  string(REGEX REPLACE "\\.proto$" "" base ${proto})
  set(GEN_DIR ${GEN_DIR}/${sub})
  file(MAKE_DIRECTORY ${GEN_DIR})
  set(src ${CMAKE_CURRENT_SOURCE_DIR}/${proto})
  if(ARG_GRPC)
    set(outs ${GEN_DIR}/${base}.grpc.pb.cc ${GEN_DIR}/${base}.grpc.pb.h)
    set(args --grpc_out=${GEN_DIR} --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN})
  else()
    set(outs ${GEN_DIR}/${base}.pb.cc ${GEN_DIR}/${base}.pb.h)
    set(args --cpp_out=${GEN_DIR})
  endif()
  add_custom_command(
    OUTPUT ${outs}
    COMMAND protobuf::protoc --proto_path=${CMAKE_CURRENT_SOURCE_DIR} ${args} ${src}
    DEPENDS ${src}
    COMMENT "protoc ${proto}")
  set(${out} ${outs} PARENT_SCOPE)
endfunction()

bandit_proto_sources(API_SRCS api bandit/v1/bandit.proto)
bandit_proto_sources(API_GRPC_SRCS api_grpc bandit/v1/bandit.proto GRPC)
bandit_proto_sources(STORAGE_SRCS storage bandit/storage/v1/records.proto)
bandit_proto_sources(CONFIG_SRCS config bandit/server/v1/server_config.proto)

add_library(api_proto STATIC ${API_SRCS})
target_include_directories(api_proto PUBLIC ${GEN_DIR}/api)
target_link_libraries(api_proto PUBLIC protobuf::libprotobuf)

add_library(api_grpc STATIC ${API_GRPC_SRCS})
target_include_directories(api_grpc PUBLIC ${GEN_DIR}/api_grpc)
target_link_libraries(api_grpc PUBLIC api_proto gRPC::grpc++)

add_library(storage_proto STATIC ${STORAGE_SRCS})
target_include_directories(storage_proto PUBLIC ${GEN_DIR}/storage)
target_link_libraries(storage_proto PUBLIC protobuf::libprotobuf)

add_library(config_proto STATIC ${CONFIG_SRCS})
target_include_directories(config_proto PUBLIC ${GEN_DIR}/config)
target_link_libraries(config_proto PUBLIC protobuf::libprotobuf)

# Generated code is not ours to keep warning-clean.
foreach(t api_proto api_grpc storage_proto config_proto)
  target_compile_options(${t} PRIVATE -w)
endforeach()
