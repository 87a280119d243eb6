#!/usr/bin/env bash
# open3d loads the shared library libusb-1.0 at import; install it when we can, else say what is missing.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so'; then exit 0; fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing the Debian package libusb-1.0-0 (needed by open3d)"
    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1) || \
        { apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null; }
    exit 0
fi
echo "gcmvs needs the system library libusb-1.0 for open3d: install it (Debian/Ubuntu: sudo apt-get install libusb-1.0-0)" >&2
exit 1
