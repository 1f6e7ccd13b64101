#!/usr/bin/env bash
# Installs Debian 12's packages that cathplan needs, only those that are missing.
# Run as root (or with sudo available). Safe to run again: it does nothing when all is there.
set -euo pipefail

PACKAGES=(
  build-essential cmake pkg-config
  libeigen3-dev coinor-libipopt-dev libnlopt-cxx-dev libsuitesparse-dev
  libprotobuf-dev protobuf-compiler libgrpc++-dev protobuf-compiler-grpc
  libcli11-dev libgtest-dev libgmock-dev libbenchmark-dev
  libassimp-dev libcgal-dev
  gnuplot-nox
  python3-numpy python3-scipy python3-grpcio python3-protobuf grpc-proto protobuf-compiler-grpc
  clang libclang-rt-14-dev
  libssl-dev openssl
  libceres-dev
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#PACKAGES[@]} packages present" >&2
  exit 0
fi

echo "setup: installing ${missing[*]}" >&2
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
