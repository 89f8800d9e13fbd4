# Cross build for aarch64 (Debian's g++-aarch64-linux-gnu): scripts/check-portable uses it
# to prove the library compiles there, scripts/build-aarch64 to build everything, run under
# qemu (scripts/run-aarch64, also ctest's emulator). Header-only dependencies come from the
# host; OpenCV from the arm64 packages scripts/setup --aarch64 unpacks.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE BOTH)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE BOTH)
set(CMAKE_CROSSCOMPILING_EMULATOR ${CMAKE_CURRENT_LIST_DIR}/../scripts/run-aarch64)
set(OpenCV_DIR ${CMAKE_CURRENT_LIST_DIR}/aarch64-opencv CACHE PATH "")
# OpenCV's own dependencies (TBB, LAPACK, X11 for GLX...) are only found at link time
# through rpath-link; scripts/run-aarch64 gives the same directories at run time.
set(_nemo_lib ${CMAKE_CURRENT_LIST_DIR}/../.cache/aarch64-sysroot/usr/lib/aarch64-linux-gnu)
set(CMAKE_EXE_LINKER_FLAGS_INIT
    "-Wl,-rpath-link,${_nemo_lib}:${_nemo_lib}/blas:${_nemo_lib}/lapack:${_nemo_lib}/../../../lib/aarch64-linux-gnu")
