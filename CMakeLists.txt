cmake_minimum_required(VERSION 3.25)
# The version is the public header's (NEMO_VERSION_MAJOR/MINOR/PATCH in api/nemo/nemo.h).
file(STRINGS api/nemo/nemo.h NEMO_VERSION REGEX "^#define NEMO_VERSION_(MAJOR|MINOR|PATCH) ")
string(REGEX REPLACE "#define NEMO_VERSION_[A-Z]+ " "" NEMO_VERSION "${NEMO_VERSION}")
string(REPLACE ";" "." NEMO_VERSION "${NEMO_VERSION}")
project(nemo VERSION ${NEMO_VERSION} DESCRIPTION "C++ inference engine for NeMO (Neural Memory Objects)"
        LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

option(NEMO_WITH_OPENCV "Build geometry/ (pose, detection, reconstruction); needs OpenCV" ON)
option(NEMO_BUILD_TESTS "Build the test suite" ON)
option(NEMO_BUILD_BENCH "Build nemo_microbench (needs Google Benchmark)" ON)
option(NEMO_BUILD_CLI "Build the nemo command line tool" ON)
option(NEMO_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(NEMO_BUILD_PYTHON "Build the Python module nemo_cpp when pybind11 is found" ON)

if(NEMO_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
add_compile_options(-Wall -Wextra)

find_package(OpenMP REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.2 REQUIRED)
find_path(STB_INCLUDE_DIR stb_image.h PATH_SUFFIXES stb REQUIRED)
# JPEG by libjpeg-turbo, as Pillow and OpenCV decode it (core/image.cpp); a build without
# it (e.g. a cross build whose sysroot lacks it) decodes JPEG with stb, which differs.
find_package(JPEG)

# --- the library: core, kernels, weights, nets, and geometry when OpenCV is on ----------
file(GLOB NEMO_SOURCES CONFIGURE_DEPENDS
     core/*.cpp kernels/*.cpp kernels/generic/*.cpp weights/*.cpp nets/*.cpp api/*.cpp)

# SIMD microkernels: the portable build compiles each ISA's file with its own flags and
# kernels/dispatch.cpp picks one at run time from the CPU; generic code needs no flags.
# A file's ISA is its name's suffix (gemm_avx2.cpp) under DIR/x86 or DIR/arm, for the
# kernels and for the benchmarks' peak probes (bench/).
set(NEMO_ISA_DEFS)
set(NEMO_ISAS)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  set(NEMO_ISA_DIR x86)
  set(NEMO_ISAS avx512 avx512vnni avx512bf16 avx2 avxvnni)
  set(NEMO_FLAGS_avx512 "-mavx512f;-mavx512bw;-mavx512dq;-mavx512vl;-mavx2;-mfma;-mf16c")
  set(NEMO_FLAGS_avx512vnni "${NEMO_FLAGS_avx512};-mavx512vnni")
  set(NEMO_FLAGS_avx512bf16 "${NEMO_FLAGS_avx512vnni};-mavx512bf16")
  set(NEMO_FLAGS_avx2 "-mavx2;-mfma;-mf16c")
  set(NEMO_FLAGS_avxvnni "${NEMO_FLAGS_avx2};-mavxvnni")
  list(APPEND NEMO_ISA_DEFS NEMO_X86=1)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "aarch64|arm64")
  set(NEMO_ISA_DIR arm)
  set(NEMO_ISAS neon neondot)  # Advanced SIMD is baseline AArch64: no flags
  set(NEMO_FLAGS_neondot "-march=armv8.2-a+dotprod")
  list(APPEND NEMO_ISA_DEFS NEMO_ARM=1)
endif()
function(nemo_isa_sources out dir)
  set(sources)
  foreach(isa IN LISTS NEMO_ISAS)
    file(GLOB files CONFIGURE_DEPENDS ${dir}/${NEMO_ISA_DIR}/*_${isa}.cpp)
    if(NEMO_FLAGS_${isa})
      set_source_files_properties(${files} PROPERTIES COMPILE_OPTIONS "${NEMO_FLAGS_${isa}}")
    endif()
    list(APPEND sources ${files})
  endforeach()
  set(${out} ${sources} PARENT_SCOPE)
endfunction()
nemo_isa_sources(NEMO_KERNEL_ISA_SOURCES kernels)
list(APPEND NEMO_SOURCES ${NEMO_KERNEL_ISA_SOURCES})

if(NEMO_WITH_OPENCV)
  find_package(OpenCV REQUIRED COMPONENTS core calib3d imgproc)
  file(GLOB NEMO_GEOMETRY_SOURCES CONFIGURE_DEPENDS geometry/*.cpp)
  list(APPEND NEMO_SOURCES ${NEMO_GEOMETRY_SOURCES})
endif()

add_library(nemo STATIC ${NEMO_SOURCES})
add_library(nemo::nemo ALIAS nemo)
# The public headers are api/nemo/*.h* (#include <nemo/nemo.h>); the source tree's root is
# the include dir of the engine's own headers, for the library, its tools and tests only.
target_include_directories(nemo PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/api> $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}>
  $<INSTALL_INTERFACE:include>)
target_include_directories(nemo PRIVATE ${STB_INCLUDE_DIR})
target_compile_definitions(nemo PRIVATE ${NEMO_ISA_DEFS})
# The public headers need none of these: a static library passes them on for linking only.
target_link_libraries(nemo PRIVATE OpenMP::OpenMP_CXX
  $<BUILD_INTERFACE:Eigen3::Eigen> $<BUILD_INTERFACE:nlohmann_json::nlohmann_json>)
if(JPEG_FOUND)
  target_link_libraries(nemo PRIVATE JPEG::JPEG)
  target_compile_definitions(nemo PRIVATE NEMO_WITH_LIBJPEG=1)
endif()
if(NEMO_WITH_OPENCV)
  target_link_libraries(nemo PRIVATE ${OpenCV_LIBS})
  target_include_directories(nemo SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(nemo PRIVATE NEMO_WITH_OPENCV=1)
endif()

# The engine as its own tools and tests see it (the CLI, benchmarks, unit tests): the
# library plus what its internal headers need.
add_library(nemo_engine INTERFACE)
target_link_libraries(nemo_engine INTERFACE nemo OpenMP::OpenMP_CXX)
if(NEMO_WITH_OPENCV)
  target_link_libraries(nemo_engine INTERFACE ${OpenCV_LIBS})
  target_include_directories(nemo_engine SYSTEM INTERFACE ${OpenCV_INCLUDE_DIRS})
  target_compile_definitions(nemo_engine INTERFACE NEMO_WITH_OPENCV=1)
endif()

# --- install + exported package: find_package(nemo CONFIG) -> nemo::nemo --------------
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
install(TARGETS nemo EXPORT nemoTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
# Only the public headers: #include <nemo/nemo.h> (C) and <nemo/nemo.hpp> (C++).
install(FILES api/nemo/nemo.h api/nemo/nemo.hpp DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/nemo)
install(FILES weights/default/model.safetensors DESTINATION ${CMAKE_INSTALL_DATADIR}/nemo/default
        OPTIONAL)
install(EXPORT nemoTargets NAMESPACE nemo:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/nemo)
configure_package_config_file(cmake/nemoConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/nemoConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/nemo)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/nemoConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/nemoConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/nemoConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/nemo)
# pkg-config --cflags --libs nemo: a static library lists everything it links against.
set(NEMO_PC_LIBS)
if(NEMO_WITH_OPENCV)
  foreach(lib ${OpenCV_LIBS})
    string(APPEND NEMO_PC_LIBS " -l${lib}")
  endforeach()
endif()
if(JPEG_FOUND)
  string(APPEND NEMO_PC_LIBS " -ljpeg")
endif()
string(APPEND NEMO_PC_LIBS " ${OpenMP_CXX_FLAGS} -lstdc++ -lm")
string(STRIP "${NEMO_PC_LIBS}" NEMO_PC_LIBS)
# The prefix of `cmake --install --prefix P` is known only then: the file is written with
# a placeholder and the install step fills it in.
set(NEMO_PC_PREFIX "@NEMO_INSTALL_PREFIX@")
configure_file(cmake/nemo.pc.in ${CMAKE_CURRENT_BINARY_DIR}/nemo.pc.in @ONLY)
install(CODE "set(NEMO_INSTALL_PREFIX \"\${CMAKE_INSTALL_PREFIX}\")
  configure_file(\"${CMAKE_CURRENT_BINARY_DIR}/nemo.pc.in\" \"${CMAKE_CURRENT_BINARY_DIR}/nemo.pc\" @ONLY)")
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/nemo.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)

# --- tools, benchmarks, tests ---------------------------------------------------------
if(NEMO_BUILD_CLI AND NOT NEMO_WITH_OPENCV)
  message(STATUS "nemo command line tool skipped: it needs NEMO_WITH_OPENCV (pose, detect)")
elseif(NEMO_BUILD_CLI)
  file(GLOB NEMO_CLI_SOURCES CONFIGURE_DEPENDS cli/*.cpp)
  list(REMOVE_ITEM NEMO_CLI_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/cli/main.cpp)
  if(NEMO_CLI_SOURCES)
    # The commands in a library of their own: the nemo binary is main.cpp over it, and the
    # Python module runs nemo encode and nemo bop's pieces in process with it (Dask workers,
    # api/python/cli_jobs.cpp).
    add_library(nemo_cli_commands STATIC ${NEMO_CLI_SOURCES})
    target_include_directories(nemo_cli_commands PRIVATE ${STB_INCLUDE_DIR})
    target_link_libraries(nemo_cli_commands PUBLIC nemo_engine nlohmann_json::nlohmann_json)
    add_executable(nemo_cli cli/main.cpp)
    set_target_properties(nemo_cli PROPERTIES OUTPUT_NAME nemo)
    target_link_libraries(nemo_cli PRIVATE nemo_cli_commands)
    # nemo track's video files, cameras and --out-video: OpenCV's videoio (not in the aarch64
    # sysroot) in a module that nemo dlopen()s only then, since its ~240 libraries would slow
    # every command's start. No nemo symbols in it (cli/video_backend.hpp).
    if(TARGET opencv_videoio)
      add_library(nemo_videoio MODULE cli/videoio/backend.cpp)
      target_include_directories(nemo_videoio PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
      target_include_directories(nemo_videoio SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
      target_link_libraries(nemo_videoio PRIVATE opencv_videoio opencv_imgproc opencv_core)
      set_target_properties(nemo_videoio PROPERTIES CXX_VISIBILITY_PRESET hidden
                            VISIBILITY_INLINES_HIDDEN ON
                            LIBRARY_OUTPUT_DIRECTORY $<TARGET_FILE_DIR:nemo_cli>)  # looked for first
      target_link_options(nemo_videoio PRIVATE -Wl,--no-undefined)
      install(TARGETS nemo_videoio LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}/nemo)
      file(RELATIVE_PATH NEMO_VIDEOIO_DIR ${CMAKE_INSTALL_FULL_BINDIR}
           ${CMAKE_INSTALL_FULL_LIBDIR}/nemo)
      add_dependencies(nemo_cli nemo_videoio)
      target_compile_definitions(nemo_cli_commands PRIVATE NEMO_HAVE_VIDEOIO=1
                                 NEMO_VIDEOIO_DIR="${NEMO_VIDEOIO_DIR}")
    endif()
    target_link_libraries(nemo_cli_commands PUBLIC ${CMAKE_DL_LIBS})
    target_compile_definitions(nemo_cli_commands PRIVATE NEMO_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
    # Installed as nemo-cpp: Debian's package nemo (Cinnamon's file manager) owns
    # /usr/bin/nemo. The build tree keeps build/nemo.
    install(PROGRAMS $<TARGET_FILE:nemo_cli> DESTINATION ${CMAKE_INSTALL_BINDIR} RENAME nemo-cpp)
  endif()
endif()

if(NEMO_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  file(GLOB NEMO_BENCH_SOURCES CONFIGURE_DEPENDS bench/*.cpp)
  if(NOT NEMO_WITH_OPENCV)  # PnP (geometry/) is not built
    list(FILTER NEMO_BENCH_SOURCES EXCLUDE REGEX "bench_pose\\.cpp$")
  endif()
  if(NEMO_BENCH_SOURCES)
    nemo_isa_sources(NEMO_BENCH_ISA_SOURCES bench)
    add_executable(nemo_microbench ${NEMO_BENCH_SOURCES} ${NEMO_BENCH_ISA_SOURCES})
    target_compile_definitions(nemo_microbench PRIVATE ${NEMO_ISA_DEFS})
    target_link_libraries(nemo_microbench PRIVATE nemo_engine benchmark::benchmark)
    target_compile_definitions(nemo_microbench PRIVATE
      NEMO_BUNDLED_WEIGHTS="${CMAKE_CURRENT_SOURCE_DIR}/weights/default/model.safetensors")
  endif()
endif()

# The Python module: for the host's interpreter (Debian's /usr/bin/python3 unless
# -DPYTHON_EXECUTABLE=...), so not in a cross build; a sanitized module could not be
# imported by an unsanitized python3.
if(NEMO_BUILD_PYTHON AND NEMO_WITH_OPENCV AND NOT CMAKE_CROSSCOMPILING AND NOT NEMO_SANITIZE)
  if(NOT PYTHON_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(PYTHON_EXECUTABLE /usr/bin/python3)
  endif()
  find_package(pybind11 2.6 CONFIG QUIET)
  if(pybind11_FOUND)
    add_subdirectory(api/python)
  else()
    message(STATUS "pybind11 not found: the Python module nemo_cpp is skipped")
  endif()
endif()

if(NEMO_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
