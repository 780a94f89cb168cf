#!/usr/bin/env bash
# Builds Debian 12's RocksDB (7.8.3, the librocksdb-dev the tree is built against) from its Debian
# source package, as a shared library instrumented with ThreadSanitizer, into a prefix:
#
#   sanitizers/build_tsan_rocksdb.sh [prefix]       (default: build-tsan/rocksdb-tsan)
#   cmake -S . -B build-tsan -G Ninja -DBANDIT_SANITIZE=thread \
#         -DBANDIT_TSAN_ABSEIL_PREFIX="$PWD/build-tsan/absl-tsan" \
#         -DBANDIT_TSAN_ROCKSDB_PREFIX="$PWD/build-tsan/rocksdb-tsan"
#
# Why: Debian's librocksdb is not built with -fsanitize=thread, so TSan sees neither its memory
# accesses nor its own synchronisation (its pthread mutexes, condition variables and std::atomic
# hand-offs are compiled inline in the library), yet it sees the interceptors (memcpy, ...) the
# library calls and our reads of what its threads wrote: reports without a race in them, or
# suppressions that would also hide real ones. The copy here is a drop-in: the same source with
# Debian's patches, configured as debian/rules configures it (CMake, build type None,
# -DPORTABLE=ON, snappy, lz4, zstd, zlib, bz2, gflags found as in Debian's build), the same
# SONAME librocksdb.so.7.8, so the one library in the process is this one
# (cmake/sanitizers.cmake gives every executable a DT_RPATH to <prefix>/lib).
# Unlike debian/rules: only the shared library (no static archive, tests, tools, benchmarks),
# -O1 -g1 (the sanitizer build's level: about half the compile time of -O2, exact reports) and
# no _FORTIFY_SOURCE (its __*_chk wrappers hide memory accesses from TSan's interceptors).
#
# Source: $ROCKSDB_SRC_DIR if it holds rocksdb_*.dsc and its tarballs (e.g. from an earlier
# `apt-get source rocksdb`), else `apt-get source rocksdb` from deb.debian.org bookworm (deb-src).
# Needs dpkg-dev (dpkg-source), cmake, ninja-build or make, g++, and the -dev packages of the
# compression libraries (libsnappy-dev liblz4-dev libzstd-dev zlib1g-dev libbz2-dev, and
# libgflags-dev; all installed by librocksdb-dev's dependencies). Takes ~1 CPU-hour (JOBS, default
# nproc, parallel compiles).
set -euo pipefail

here="$(cd "$(dirname "$0")/.." && pwd)"
# shellcheck source=sanitizers/debian_source.sh
source "$here/sanitizers/debian_source.sh"
prefix="$(realpath -m "${1:-$here/build-tsan/rocksdb-tsan}")"
work="$prefix.work"
jobs="${JOBS:-$(nproc)}"
version="7.8.3"
soname="librocksdb.so.7.8"

mkdir -p "$work"
cd "$work"

# 1. The source package (orig tarball + Debian patches), unpacked with the patches applied.
if [[ ! -f src/include/rocksdb/version.h ]]; then
  # Applies debian/patches (series): library_version.patch sets the SONAME to major.minor.
  unpack_debian_source rocksdb "$version" "${ROCKSDB_SRC_DIR:-}"
fi
grep -q 'rocksdb_VERSION_LIB' src/cmake/modules/ReadVersion.cmake || {
  echo "build_tsan_rocksdb: src lacks Debian's patches (library_version.patch)" >&2
  exit 1
}

# 2. Configure as debian/rules does (dh_auto_configure --buildsystem=cmake: build type None,
#    dpkg-buildflags' flags; WITH_BZ2/LZ4/ZLIB/ZSTD/SNAPPY=ON, ROCKSDB_BUILD_SHARED=ON,
#    PORTABLE=ON, FAIL_ON_WARNINGS=OFF), without the tests, tools and benchmarks, plus TSan.
#    Build type None keeps RTTI on (RocksDB adds -fno-rtti only to the Release flags), as
#    Debian's library has it. liburing: off, as in Debian's build (its library links none).
#    RocksDB's own CMakeLists uses ccache when it finds it.
generator=()
command -v ninja >/dev/null && generator=(-G Ninja)
flags="-O1 -g1 -fno-omit-frame-pointer -fsanitize=thread -fstack-protector-strong -Wformat -Werror=format-security"
cmake -S src -B build "${generator[@]}" \
  -DCMAKE_BUILD_TYPE=None \
  -DCMAKE_C_FLAGS="$flags" \
  -DCMAKE_CXX_FLAGS="$flags" \
  -DCMAKE_SHARED_LINKER_FLAGS="-fsanitize=thread -Wl,-z,relro -Wl,-z,now" \
  -DCMAKE_INSTALL_PREFIX="$prefix" \
  -DCMAKE_INSTALL_LIBDIR=lib \
  -DWITH_BZ2=ON -DWITH_LZ4=ON -DWITH_ZLIB=ON -DWITH_ZSTD=ON -DWITH_SNAPPY=ON \
  -DWITH_LIBURING=OFF \
  -DROCKSDB_BUILD_SHARED=ON \
  -DPORTABLE=ON \
  -DFAIL_ON_WARNINGS=OFF \
  -DWITH_TESTS=OFF -DWITH_ALL_TESTS=OFF -DWITH_BENCHMARK_TOOLS=OFF -DWITH_CORE_TOOLS=OFF \
  -DWITH_TOOLS=OFF -DWITH_TRACE_TOOLS=OFF -DWITH_EXAMPLES=OFF -DWITH_BENCHMARK=OFF

# 3. Build the shared library only (the static archive would compile every file again).
cmake --build build -j"$jobs" --target rocksdb-shared

# 4. Install it: the library (component "runtime": the shared target alone), the headers, and a
#    package config exporting RocksDB::rocksdb-shared as Debian's does, so find_package(RocksDB
#    CONFIG) finds this copy first. (cmake --install of everything would need the static archive.)
cmake --install build --component runtime >/dev/null
rm -rf "$prefix/include/rocksdb"
mkdir -p "$prefix/include" "$prefix/lib/cmake/rocksdb"
cp -a src/include/rocksdb "$prefix/include/"
cp build/RocksDBConfigVersion.cmake "$prefix/lib/cmake/rocksdb/"
cat >"$prefix/lib/cmake/rocksdb/RocksDBConfig.cmake" <<X
# RocksDB $version instrumented with ThreadSanitizer (sanitizers/build_tsan_rocksdb.sh).
include(CMakeFindDependencyMacro)
find_dependency(Threads)
if(NOT TARGET RocksDB::rocksdb-shared)
  add_library(RocksDB::rocksdb-shared SHARED IMPORTED)
  set_target_properties(RocksDB::rocksdb-shared PROPERTIES
    IMPORTED_LOCATION "\${CMAKE_CURRENT_LIST_DIR}/../../librocksdb.so.$version"
    IMPORTED_SONAME "$soname"
    INTERFACE_INCLUDE_DIRECTORIES "\${CMAKE_CURRENT_LIST_DIR}/../../../include"
    INTERFACE_LINK_LIBRARIES "Threads::Threads")
endif()
X

# The SONAME must be Debian's, and the compression libraries Debian's package links.
got="$(readelf -d "$prefix/lib/librocksdb.so.$version" | sed -n 's/.*SONAME.*\[\(.*\)\]/\1/p')"
[[ "$got" == "$soname" ]] || {
  echo "build_tsan_rocksdb: SONAME '$got', want $soname" >&2
  exit 1
}
needed="$(readelf -d "$prefix/lib/librocksdb.so.$version" | sed -n 's/.*NEEDED.*\[\(.*\)\]/\1/p')"
for lib in libsnappy.so.1 libz.so.1 libbz2.so.1.0 liblz4.so.1 libzstd.so.1 libtsan.so.2; do
  grep -qx "$lib" <<<"$needed" || {
    echo "build_tsan_rocksdb: $prefix/lib/librocksdb.so.$version does not link $lib" >&2
    exit 1
  }
done
echo "TSan-instrumented RocksDB $version in $prefix"
