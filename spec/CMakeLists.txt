# The API's model spec beyond the generated message (defaults, validation, conversions to the
# bandit/ types, snapshot checks) and request-field conversion: shared by server and client.
add_library(spec STATIC model_spec.cc request_validation.cc)
bandit_module(spec spec)
target_link_libraries(spec PUBLIC bandit api_proto absl::status absl::statusor absl::strings)
