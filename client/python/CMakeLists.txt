# The Python client (client/python/bandit_client): its gRPC stubs are generated here, into the
# build tree (never committed), from the same proto/bandit/v1/bandit.proto as the C++ code, with
# protoc and Debian's grpc_python_plugin (package protobuf-compiler-grpc). Use:
#   PYTHONPATH=<build>/client/python/gen:client/python /usr/bin/python3 ...
# (the test runs with PYTHONDONTWRITEBYTECODE=1, so it leaves no __pycache__ in the sources)
# Its test runs under ctest with /usr/bin/python3 (Debian's python3-grpcio, python3-protobuf);
# it skips (exit 77) when that interpreter lacks them.
find_program(GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(NOT GRPC_PYTHON_PLUGIN)
  message(STATUS "grpc_python_plugin not found: the Python client stubs and test are skipped")
  return()
endif()

set(PY_GEN ${CMAKE_CURRENT_BINARY_DIR}/gen)
set(PY_PROTO ${PROJECT_SOURCE_DIR}/proto/bandit/v1/bandit.proto)
set(PY_STUBS ${PY_GEN}/bandit/v1/bandit_pb2.py ${PY_GEN}/bandit/v1/bandit_pb2_grpc.py)
add_custom_command(
  OUTPUT ${PY_STUBS}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${PY_GEN}
  COMMAND protobuf::protoc --proto_path=${PROJECT_SOURCE_DIR}/proto --python_out=${PY_GEN}
    --grpc_python_out=${PY_GEN} --plugin=protoc-gen-grpc_python=${GRPC_PYTHON_PLUGIN} ${PY_PROTO}
  DEPENDS ${PY_PROTO}
  COMMENT "protoc (Python) bandit/v1/bandit.proto")
add_custom_target(python_client ALL DEPENDS ${PY_STUBS})

if(BANDIT_BUILD_TESTS)
  set(PY_INTERPRETER /usr/bin/python3)
  bandit_test_timeout(py_timeout 600)  # cmake/sanitizers.cmake
  add_test(NAME python_client_test
    COMMAND ${PY_INTERPRETER} ${CMAKE_CURRENT_SOURCE_DIR}/test_bandit_client.py -v)
  set_tests_properties(python_client_test PROPERTIES
    SKIP_RETURN_CODE 77
    TIMEOUT ${py_timeout}
    LABELS integration
    ENVIRONMENT
      "PYTHONPATH=${PY_GEN}:${CMAKE_CURRENT_SOURCE_DIR};BANDIT_SERVER=$<TARGET_FILE:bandit-server>;PYTHONDONTWRITEBYTECODE=1")
  if(NOT EXISTS ${PY_INTERPRETER})
    # Registered anyway so ctest reports it skipped (77) rather than silently absent.
    set_tests_properties(python_client_test PROPERTIES DISABLED TRUE)
  endif()
endif()
