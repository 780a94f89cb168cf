// The owner of the gRPC tests' precompiled header (tests/CMakeLists.txt, BANDIT_TEST_PCH): CMake
// builds a target's PCH only for a target with a source; the tests reuse it (REUSE_FROM).
