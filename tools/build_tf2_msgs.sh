#!/usr/bin/env bash
# Build the minimal interface package interfaces/tf2_msgs (TFMessage, the /tf type; no tf2_msgs wheel exists) with
# the pinned rosidl/ament wheels, plain cmake and g++, and install it into the venv the way the ROS wheels lay out
# theirs: <venv>/lib/lib*.so, <venv>/share/{tf2_msgs,ament_index}, <venv>/lib/python3.X/site-packages/tf2_msgs.
# At run time the libraries are found like the wheels' own: the ros_wheels_bootstrapper .pth re-executes the venv's
# python with <venv>/lib on LD_LIBRARY_PATH, so nothing has to be set by the user.
# Idempotent: skips when a ROS install on AMENT_PREFIX_PATH has tf2_msgs, or when tf2_msgs already imports in the
# venv with Jazzy's TFMessage type hash.  Usage: tools/build_tf2_msgs.sh [VENV]   (default: ./.venv)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$(cd "${1:-$ROOT/.venv}" && pwd)"
PY="$VENV/bin/python"
SRC="$ROOT/interfaces/tf2_msgs"
BUILD="$VENV/build/tf2_msgs"
LOG="$VENV/build/tf2_msgs.log"
# RIHS01 type description hash of Jazzy's tf2_msgs/msg/TFMessage (it depends on the fields only, not on the package).
WANT="RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"

# Prints the compiled-in type hash of the importable TFMessage (from its rosidl_typesupport_c handle), or fails.
HASH_PY='
import ctypes
from tf2_msgs.msg import TFMessage
TFMessage.__class__.__import_type_support__()
get = ctypes.pythonapi.PyCapsule_GetPointer
get.restype, get.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
class Hash(ctypes.Structure): _fields_ = [("version", ctypes.c_uint8), ("value", ctypes.c_uint8 * 32)]
class TypeSupport(ctypes.Structure):  # rosidl_message_type_support_t, up to get_type_hash_func
    _fields_ = [("identifier", ctypes.c_char_p), ("data", ctypes.c_void_p), ("func", ctypes.c_void_p),
                ("get_type_hash", ctypes.CFUNCTYPE(ctypes.POINTER(Hash), ctypes.c_void_p))]
ts = TypeSupport.from_address(get(TFMessage.__class__._TYPE_SUPPORT, None))
h = ts.get_type_hash(ctypes.addressof(ts)).contents
print(f"RIHS{h.version:02}_{bytes(h.value).hex()}")
'
installed_hash() { "$PY" -c "$HASH_PY" 2>/dev/null || true; }

# A ROS install (e.g. a sourced /opt/ros/jazzy) that provides tf2_msgs wins; its hash must still be Jazzy's.
IFS=: read -ra prefixes <<< "${AMENT_PREFIX_PATH:-}"
for prefix in "${prefixes[@]}"; do
  [ -n "$prefix" ] && [ "$prefix" != "$VENV" ] && [ -f "$prefix/share/tf2_msgs/package.xml" ] || continue
  if ! grep -qs "$WANT" "$prefix/share/tf2_msgs/msg/TFMessage.json"; then
    echo "[setup] $prefix/share/tf2_msgs lacks Jazzy's TFMessage type hash $WANT" >&2; exit 1
  fi
  exit 0
done

# Already built and importable with the right hash: nothing to do.
[ "$(installed_hash)" = "$WANT" ] && exit 0

echo "[setup] building tf2_msgs into $VENV (first run only; ~10 s)"
rm -rf "$BUILD"; mkdir -p "$BUILD"
# Only the venv's ROS prefix takes part: ament's CMake index reads AMENT_PREFIX_PATH, find_package CMAKE_PREFIX_PATH.
# Linters off (BUILD_TESTING=OFF).  The wheels' foreign Python include dirs are fixed up in the CMakeLists.txt.
if ! ( export AMENT_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH" && unset CMAKE_PREFIX_PATH &&
       cmake -S "$SRC" -B "$BUILD" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
         -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$PY" &&
       cmake --build "$BUILD" -j "$(nproc)" &&
       cmake --install "$BUILD" ) >"$LOG" 2>&1; then
  tail -n 30 "$LOG" >&2; echo "[setup] tf2_msgs build failed; full log: $LOG" >&2; exit 1
fi

got="$(installed_hash)"
if [ "$got" != "$WANT" ]; then
  echo "[setup] tf2_msgs built, but TFMessage's type hash is '${got:-not importable}', want $WANT; log: $LOG" >&2
  exit 1
fi
