#!/usr/bin/env bash
# Builds Debian 12's Abseil (20220623.1, the libabsl-dev the tree is built against) from its Debian
# source package, as shared libraries instrumented with ThreadSanitizer, into a prefix:
#
#   sanitizers/build_tsan_abseil.sh [prefix]        (default: build-tsan/absl-tsan)
#   cmake -S . -B build-tsan -G Ninja -DBANDIT_SANITIZE=thread \
#         -DBANDIT_TSAN_ABSEIL_PREFIX="$PWD/build-tsan/absl-tsan"
#
# Why: Debian's libabsl is not built with -fsanitize=thread, so TSan cannot see absl::Mutex's
# happens-before edges and reports correctly locked code as racy. gRPC links the system libabsl,
# so the copy here must be a drop-in: the same source with Debian's patches (inline namespace
# `debian3`, absl::optional/string_view/any/variant as their own types, hardened mode), C++17
# and the same SONAMEs (libabsl_*.so.20220623), as debian/rules builds it. The TSan build then
# loads this copy for our code and for gRPC alike: one Abseil in the process
# (cmake/sanitizers.cmake gives every executable a DT_RPATH to <prefix>/lib).
#
# Source: $ABSL_SRC_DIR if it holds abseil_*.dsc and its tarballs (e.g. from an earlier
# `apt-get source abseil`), else `apt-get source abseil` from deb.debian.org bookworm (deb-src).
# Needs dpkg-dev (dpkg-source), cmake, ninja-build or make, g++. Takes ~15 min on 2 cores.
set -euo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
# shellcheck source=sanitizers/debian_source.sh
source "$here/sanitizers/debian_source.sh"
prefix="$(realpath -m "${1:-$here/build-tsan/absl-tsan}")"
work="$prefix.work"
jobs="${JOBS:-$(nproc)}"
version="20220623.1"

mkdir -p "$work"
cd "$work"

# 1. The source package (orig tarball + Debian patches), unpacked with the patches applied.
if [[ ! -f src/absl/base/options.h ]]; then
  # Applies debian/patches (series): configure.diff sets the SONAMEs and options.h.
  unpack_debian_source abseil "$version" "${ABSL_SRC_DIR:-}"
fi
grep -q 'ABSL_OPTION_INLINE_NAMESPACE_NAME debian3' src/absl/base/options.h || {
  echo "build_tsan_abseil: src/absl/base/options.h lacks Debian's patches" >&2
  exit 1
}

# 2. Configure as debian/rules does for the shared build (-DCMAKE_CXX_STANDARD=17
#    -DBUILD_SHARED_LIBS=ON, build type None with dpkg-buildflags' flags), plus TSan.
#    -O2 as Debian; -g1 (line tables) is enough for TSan's reports. No _FORTIFY_SOURCE: its
#    __*_chk wrappers hide memory accesses from TSan's interceptors (it does not change the ABI).
generator=()
command -v ninja >/dev/null && generator=(-G Ninja)
launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
flags="-O2 -g1 -fno-omit-frame-pointer -fsanitize=thread -fstack-protector-strong -Wformat -Werror=format-security"
cmake -S src -B build "${generator[@]}" "${launcher[@]}" \
  -DCMAKE_BUILD_TYPE=None \
  -DCMAKE_CXX_STANDARD=17 \
  -DBUILD_SHARED_LIBS=ON \
  -DBUILD_TESTING=OFF \
  -DCMAKE_CXX_FLAGS="$flags" \
  -DCMAKE_SHARED_LINKER_FLAGS="-fsanitize=thread -Wl,-z,relro -Wl,-z,now" \
  -DCMAKE_INSTALL_PREFIX="$prefix" \
  -DCMAKE_INSTALL_LIBDIR=lib

# 3. Build and install (headers, libabsl_*.so.20220623, abslConfig.cmake for find_package).
cmake --build build -j"$jobs"
cmake --install build >/dev/null

# The SONAMEs must match the system's, or gRPC would still load the uninstrumented copy.
for lib in synchronization strings time; do
  soname="$(readelf -d "$prefix/lib/libabsl_$lib.so" | sed -n 's/.*SONAME.*\[\(.*\)\]/\1/p')"
  [[ "$soname" == "libabsl_$lib.so.20220623" ]] || {
    echo "build_tsan_abseil: libabsl_$lib has SONAME '$soname', want libabsl_$lib.so.20220623" >&2
    exit 1
  }
done
echo "TSan-instrumented Abseil $version in $prefix"
