#!/usr/bin/env bash
# Install TORCS (Debian's package) and build the cpjax_bridge robot into a user TORCS directory.
# Also installs Mesa's EGL (libegl1, libegl-mesa0: a few hundred kB beside TORCS's Mesa), with which
# MuJoCo's renderer draws headless, without a display or a GPU (`cpjax frames`, MuJoCo sweeps).
#
#   bash torcs/install.sh            # into ${CPJAX_TORCS_HOME:-~/.cache/cpjax/torcs}
#
# Never writes system directories other than through apt-get: the user directory mirrors the
# system modules/ and lib/ with symlinks and holds drivers/cpjax_bridge/cpjax_bridge.so, so
# `torcs-bin -L <user dir>` loads our robot.  Needs root (or sudo) only when the packages are absent.
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
sys_lib=/usr/lib/x86_64-linux-gnu/torcs
home="${CPJAX_TORCS_HOME:-$HOME/.cache/cpjax/torcs}"

as_root() {
  if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi
}

need_packages() {
  [ -x "$sys_lib/torcs-bin" ] || return 0
  [ -f /usr/include/plib/sg.h ] || return 0
  command -v g++ >/dev/null || return 0
  [ -e /usr/lib/x86_64-linux-gnu/libEGL_mesa.so.0 ] || return 0
  return 1
}

if need_packages; then
  echo "cpjax torcs: installing torcs, libplib-dev, g++, libegl1 and libegl-mesa0 with apt-get"
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq torcs libplib-dev g++ libegl1 libegl-mesa0 >/dev/null
fi

mkdir -p "$home/drivers/cpjax_bridge"
for sub in modules lib; do
  ln -sfn "$sys_lib/$sub" "$home/$sub"
done
g++ -O2 -shared -fPIC -D_DEFAULT_SOURCE -DSHM -Wall -I"$here/include" \
  "$here/robot/cpjax_bridge.cpp" -o "$home/drivers/cpjax_bridge/cpjax_bridge.so" \
  -L"$sys_lib/lib" -lrobottools -ltgf -Wl,-rpath,"$sys_lib/lib"
mkdir -p "$home/templates"  # what cpjax.envs.torcs fills in for each race
cp "$here/robot/cpjax_bridge.xml" "$here/races/race.xml" "$home/templates/"
echo "cpjax torcs: robot built in $home (set CPJAX_TORCS_HOME to the same path if not the default)"
