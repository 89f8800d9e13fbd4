# Every tests/unit/test_*.cpp, tests/golden/test_*.cpp and tests/e2e/test_*.cpp is its own executable (so one
# area's build break does not hide another's results); Catch2 test cases become CTest
# tests. Golden test cases are named "golden ..." (see docs/architecture.md).
find_package(Catch2 2 REQUIRED)
include(Catch)

# No test writes to the user's packing cache (weights/pack_cache.hpp): every test runs with
# NEMO_CACHE_DIR=off; the cache's own tests name a directory of theirs.
set(NEMO_TEST_ENV NEMO_CACHE_DIR=off)
function(nemo_tests_without_cache)
  get_property(tests DIRECTORY PROPERTY TESTS)
  foreach(t ${tests})
    get_test_property(${t} ENVIRONMENT env)
    if(NOT env MATCHES "NEMO_CACHE_DIR=")
      set_property(TEST ${t} APPEND PROPERTY ENVIRONMENT ${NEMO_TEST_ENV})
    endif()
  endforeach()
endfunction()

add_library(nemo_catch_main OBJECT catch_main.cpp)
target_link_libraries(nemo_catch_main PUBLIC Catch2::Catch2)

file(GLOB NEMO_TEST_SOURCES CONFIGURE_DEPENDS unit/test_*.cpp golden/test_*.cpp)
if(NEMO_WITH_OPENCV)  # tests/e2e runs the bundled trained model through pose and detection
  file(GLOB NEMO_E2E_SOURCES CONFIGURE_DEPENDS e2e/test_*.cpp)
  if(NOT TARGET opencv_videoio)  # test_track writes a video (not in the aarch64 sysroot)
    list(FILTER NEMO_E2E_SOURCES EXCLUDE REGEX "test_track\\.cpp$")
  endif()
  list(APPEND NEMO_TEST_SOURCES ${NEMO_E2E_SOURCES})
endif()
# The nemo command as tests run it: in a cross build (scripts/test --aarch64) a wrapper that
# starts it under the emulator, since a test's child process is not emulated by itself.
if(TARGET nemo_cli)
  set(NEMO_CLI_BINARY $<TARGET_FILE:nemo_cli>)
  if(CMAKE_CROSSCOMPILING_EMULATOR)  # the scripts call one program: nemo under the emulator
    list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " emulator)
    set(NEMO_CLI_BINARY ${CMAKE_BINARY_DIR}/nemo-emulated)
    file(GENERATE OUTPUT ${NEMO_CLI_BINARY}
         CONTENT "#!/bin/sh\nexec ${emulator} $<TARGET_FILE:nemo_cli> \"$@\"\n"
         FILE_PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE GROUP_READ GROUP_EXECUTE)
  endif()
endif()

foreach(src ${NEMO_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src} $<TARGET_OBJECTS:nemo_catch_main>)
  target_link_libraries(${name} PRIVATE nemo_engine Catch2::Catch2 nlohmann_json::nlohmann_json)
  target_compile_definitions(${name} PRIVATE
    NEMO_TESTS_DIR="${CMAKE_CURRENT_SOURCE_DIR}"
    NEMO_BUILD_DIR="${CMAKE_BINARY_DIR}")
  catch_discover_tests(${name} DISCOVERY_MODE PRE_TEST PROPERTIES ENVIRONMENT ${NEMO_TEST_ENV})
  # These also run the built nemo command (test_util.hpp run_nemo).
  if(TARGET nemo_cli AND name MATCHES "^test_(icp|mesh|bop|track_rgbd)$")
    target_compile_definitions(${name} PRIVATE NEMO_CLI="${NEMO_CLI_BINARY}")
    add_dependencies(${name} nemo_cli)
  endif()
endforeach()
if(TARGET test_track)  # writes its own test video and runs the nemo binary on it
  target_link_libraries(test_track PRIVATE opencv_videoio)
endif()

# aarch64 under qemu (scripts/test --aarch64): the suite runs on qemu's default CPU "max",
# which has Armv8.2 dotprod (neondot); these run the int8 tests (a second or so) with the
# expectation checked, and again as a Cortex-A53 without dotprod, on the generic int8 path.
if(CMAKE_CROSSCOMPILING AND CMAKE_SYSTEM_PROCESSOR MATCHES "aarch64|arm64")
  add_test(NAME int8_with_dotprod COMMAND test_gemm_i8 "[int8]")
  set_tests_properties(int8_with_dotprod PROPERTIES ENVIRONMENT "QEMU_CPU=max;NEMO_EXPECT_DOTPROD=1")
  add_test(NAME int8_without_dotprod COMMAND test_gemm_i8 "[int8]")
  set_tests_properties(int8_without_dotprod PROPERTIES
                       ENVIRONMENT "QEMU_CPU=cortex-a53;NEMO_EXPECT_DOTPROD=0")
endif()

# The fuzz targets (tests/fuzz/fuzz_*.cpp) on their committed regression inputs and seed
# corpora, in every build (sanitized and emulated too): each target linked with a small
# main instead of libFuzzer, so this needs no clang. scripts/fuzz does the long runs.
file(GLOB NEMO_FUZZ_TARGETS CONFIGURE_DEPENDS fuzz/fuzz_*.cpp)
if(NOT NEMO_WITH_OPENCV)  # geometry/ (the mesh reader) is not built
  list(FILTER NEMO_FUZZ_TARGETS EXCLUDE REGEX "fuzz_mesh\\.cpp$")
endif()
foreach(src ${NEMO_FUZZ_TARGETS})
  get_filename_component(name ${src} NAME_WE)
  string(REGEX REPLACE "^fuzz_" "" target ${name})
  add_executable(replay_${name} ${src} fuzz/replay_main.cpp)
  target_link_libraries(replay_${name} PRIVATE nemo_engine nlohmann_json::nlohmann_json)
  # The BOP readers and the option values live in cli/, which the library does not hold.
  if(target STREQUAL "bop")
    target_sources(replay_${name} PRIVATE ${CMAKE_SOURCE_DIR}/cli/bop_io.cpp)
  elseif(target STREQUAL "options")
    target_sources(replay_${name} PRIVATE ${CMAKE_SOURCE_DIR}/cli/option_values.cpp ${CMAKE_SOURCE_DIR}/cli/args.cpp)
  endif()
  set(inputs)
  foreach(dir regressions corpus)
    if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/${dir}/${target})
      list(APPEND inputs ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/${dir}/${target})
    endif()
  endforeach()
  add_test(NAME ${name}_replay COMMAND replay_${name} ${inputs})
endforeach()

# Tests that run the built nemo binary (tests/cli/*.sh), each a CTest test.
if(TARGET nemo_cli)
  file(GLOB NEMO_CLI_TESTS CONFIGURE_DEPENDS cli/test_*.sh)
  foreach(script ${NEMO_CLI_TESTS})
    get_filename_component(name ${script} NAME_WE)
    add_test(NAME cli_${name} COMMAND bash ${script} ${NEMO_CLI_BINARY} ${CMAKE_SOURCE_DIR})
  endforeach()
endif()

# What follows checks the host's build and the Python reference: a cross build (run under
# an emulator, scripts/test --aarch64) has the tests above only.
nemo_tests_without_cache()
if(CMAKE_CROSSCOMPILING)
  return()
endif()

# nemo track's memory over 5,000 frames (tests/cli/soak_track.sh, ~15 s): a native figure,
# so not under the sanitizers (nor, above, the emulator).
if(TARGET nemo_cli AND NOT NEMO_SANITIZE)
  add_test(NAME track_soak COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli/soak_track.sh
           ${NEMO_CLI_BINARY} ${CMAKE_SOURCE_DIR})
endif()

# find_package(nemo CONFIG) from an installed tree, as a user's project does.
add_test(NAME install_consumer COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install/run.sh
         ${CMAKE_BINARY_DIR} ${CMAKE_SOURCE_DIR})

# The library also builds without OpenCV and for aarch64 (cross compiler from
# scripts/setup --portable, which scripts/test runs).
find_program(NEMO_AARCH64_CXX aarch64-linux-gnu-g++)
if(NEMO_AARCH64_CXX)
  add_test(NAME portable_builds COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/check-portable
           ${CMAKE_BINARY_DIR}/portable)
endif()

# The official loader's 8-bit pixels (Pillow) and nemo encode/decode on photos against the
# reference fed through it (tests/image/test_pillow_path.py), when python3-pil is installed.
add_executable(image_probe image/image_probe.cpp)
target_link_libraries(image_probe PRIVATE nemo_engine)
execute_process(COMMAND /usr/bin/python3 -c "import PIL, numpy"
                RESULT_VARIABLE NEMO_HAVE_PIL OUTPUT_QUIET ERROR_QUIET)
if(NEMO_HAVE_PIL EQUAL 0)
  add_test(NAME image_pillow_path COMMAND /usr/bin/python3
           ${CMAKE_CURRENT_SOURCE_DIR}/image/test_pillow_path.py $<TARGET_FILE:image_probe>
           $<$<TARGET_EXISTS:nemo_cli>:${NEMO_CLI_BINARY}>)
else()
  message(STATUS "python3-pil not found: the Pillow image path test is skipped")
endif()

# The PyTorch reference's own tests, when Debian's python3-torch is installed.
execute_process(COMMAND /usr/bin/python3 -c "import torch, numpy"
                RESULT_VARIABLE NEMO_HAVE_TORCH OUTPUT_QUIET ERROR_QUIET)
if(NEMO_HAVE_TORCH EQUAL 0)
  file(GLOB NEMO_PY_TESTS CONFIGURE_DEPENDS reference/test_*.py reference/train/test_*.py)
  foreach(script ${NEMO_PY_TESTS})
    get_filename_component(name ${script} NAME_WE)
    add_test(NAME reference_${name} COMMAND /usr/bin/python3 ${script}
             WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  endforeach()
  # one_shot.py end to end on a 60-second budget; then the engine loads and runs its model.
  if(TARGET nemo_cli)
    set_tests_properties(reference_test_one_shot PROPERTIES
                         ENVIRONMENT NEMO_CLI=$<TARGET_FILE:nemo_cli> TIMEOUT 400)
  endif()
  # The same numbers under every other BLAS installed here (skipped when there is none).
  add_test(NAME reference_other_blas COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/reference/other_blas.sh)
  set_tests_properties(reference_other_blas PROPERTIES SKIP_RETURN_CODE 77)
  # The Python module's tests (pytest; exit status 5, a failure, when nothing is collected).
  # They compare with the golden tensors through the reference's reader, so they need torch
  # too; the module itself never imports it.
  if(TARGET nemo_cpp_core)
    add_test(NAME python_module
             COMMAND ${PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/python
             WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
    set_tests_properties(python_module PROPERTIES
        ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python;NEMO_CLI=$<TARGET_FILE:nemo_cli>;NEMO_BUILD_DIR=${CMAKE_BINARY_DIR}")
  endif()
else()
  message(STATUS "python3-torch not found: the PyTorch reference tests are skipped")
endif()
nemo_tests_without_cache()
