// Default runtime options of the sanitizers, compiled into every executable of a
// -DBANDIT_SANITIZE=... build (cmake/sanitizers.cmake). The runtimes call these hooks before
// reading ASAN_OPTIONS / UBSAN_OPTIONS / TSAN_OPTIONS, which therefore still override them.
// The suppression files are explained entry by entry; keep them narrow (a third-party library
// frame, never our code).

#ifndef BANDIT_SANITIZER_DIR
#error "BANDIT_SANITIZER_DIR must name the sanitizers/ folder"
#endif
// A TSan build's suppressions: tsan.supp, and tsan-rocksdb.supp if its RocksDB is not
// instrumented, joined by cmake/sanitizers.cmake into the build tree.
#ifndef BANDIT_TSAN_SUPPRESSIONS
#define BANDIT_TSAN_SUPPRESSIONS BANDIT_SANITIZER_DIR "/tsan.supp"
#endif

extern "C" {

// Leaks are errors (LeakSanitizer runs at exit); a failing test prints the report.
__attribute__((visibility("default"), used)) const char* __asan_default_options() {
  return "detect_leaks=1:detect_stack_use_after_return=1:strict_init_order=1:"
         "check_initialization_order=1";
}

__attribute__((visibility("default"), used)) const char* __lsan_default_options() {
  return "suppressions=" BANDIT_SANITIZER_DIR "/lsan.supp:print_suppressions=0";
}

// -fno-sanitize-recover=undefined already aborts on UB; print where.
__attribute__((visibility("default"), used)) const char* __ubsan_default_options() {
  return "print_stacktrace=1:halt_on_error=1:suppressions=" BANDIT_SANITIZER_DIR "/ubsan.supp";
}

// halt_on_error: the first race fails the test (exit code 66) instead of scrolling past.
__attribute__((visibility("default"), used)) const char* __tsan_default_options() {
  return "halt_on_error=1:second_deadlock_stack=1:history_size=4:"
         "suppressions=" BANDIT_TSAN_SUPPRESSIONS ":print_suppressions=0";
}

}  // extern "C"
