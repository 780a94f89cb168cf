# Sourced by sanitizers/build_tsan_*.sh (not run on its own).
#
# unpack_debian_source PACKAGE VERSION [DIR]: unpacks Debian 12's source package PACKAGE
# (upstream VERSION, any Debian revision) into ./src with its debian/patches applied. The .dsc
# and tarballs come from DIR when it holds PACKAGE_VERSION-*.dsc (an earlier `apt-get source`),
# else from deb.debian.org bookworm through a deb-src list of its own in ./src.sources (the
# machine's apt sources are left as they are). Needs dpkg-dev (dpkg-source).
unpack_debian_source() {
  local pkg="$1" version="$2" dir="${3:-}" dsc=""
  if [[ -n "$dir" ]]; then
    dsc="$(ls "$dir"/"$pkg"_"$version"-*.dsc 2>/dev/null | head -n1 || true)"
  fi
  if [[ -z "$dsc" ]]; then
    cat >"$PWD/src.sources" <<'X'
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: bookworm
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
X
    local apt_src=(-o Dir::Etc::sourcelist="$PWD/src.sources" -o Dir::Etc::sourceparts=-)
    apt-get "${apt_src[@]}" update
    mkdir -p "$PWD/download"
    (cd "$PWD/download" && apt-get "${apt_src[@]}" --download-only source "$pkg")
    dsc="$(ls "$PWD"/download/"$pkg"_"$version"-*.dsc | head -n1)"
  fi
  rm -rf src
  dpkg-source -x "$dsc" src
}
