# The math: posteriors, policies, regret and off-policy estimators. Eigen and Abseil only, no I/O.
file(GLOB BANDIT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(bandit STATIC ${BANDIT_SOURCES})
target_include_directories(bandit PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(bandit PUBLIC Eigen3::Eigen absl::status absl::statusor absl::strings)
