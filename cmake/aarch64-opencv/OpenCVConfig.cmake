# find_package(OpenCV) for the aarch64 cross build: the arm64 OpenCV modules that
# scripts/setup --aarch64 unpacks into .cache/aarch64-sysroot. Debian's own OpenCVConfig
# lists every module and refuses to load unless all of them are there; this one defines
# the modules geometry/ uses, as imported targets named like Debian's (the headers travel
# with the targets, so nothing under the source tree lands in nemo's exported interface).
get_filename_component(_nemo_sysroot ${CMAKE_CURRENT_LIST_DIR}/../../.cache/aarch64-sysroot
                       ABSOLUTE)
set(OpenCV_VERSION 4.6.0)
set(OpenCV_INCLUDE_DIRS)
set(OpenCV_LIBS opencv_core opencv_imgproc opencv_calib3d)
foreach(_m IN LISTS OpenCV_LIBS)
  if(NOT TARGET ${_m})
    add_library(${_m} SHARED IMPORTED)
    set_target_properties(${_m} PROPERTIES
      IMPORTED_LOCATION ${_nemo_sysroot}/usr/lib/aarch64-linux-gnu/lib${_m}.so
      INTERFACE_INCLUDE_DIRECTORIES
        "${_nemo_sysroot}/usr/include/opencv4;${_nemo_sysroot}/usr/include/aarch64-linux-gnu/opencv4")
  endif()
endforeach()
include(FindPackageHandleStandardArgs)
find_library(OpenCV_CORE_LIBRARY opencv_core PATHS ${_nemo_sysroot}/usr/lib/aarch64-linux-gnu
             NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH)
find_package_handle_standard_args(OpenCV
  REQUIRED_VARS OpenCV_CORE_LIBRARY VERSION_VAR OpenCV_VERSION
  REASON_FAILURE_MESSAGE "run scripts/setup --aarch64")
