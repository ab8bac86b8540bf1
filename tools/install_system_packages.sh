#!/usr/bin/env bash
# The Debian packages the workspace build needs (CMake and a C/C++ compiler for forceband_msgs).
set -euo pipefail
echo "==> installing Debian packages: cmake g++ (needs root)"
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq cmake g++ >/dev/null
