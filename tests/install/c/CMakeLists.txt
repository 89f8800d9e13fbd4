# A user's C project (tests/install/run.sh). The program is C11, compiled by the C compiler;
# CXX is enabled as well because libnemo.a is C++ and links with the C++ runtime.
cmake_minimum_required(VERSION 3.25)
project(nemo_consumer_c LANGUAGES C CXX)
set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
find_package(nemo CONFIG REQUIRED)
add_executable(consumer_c consumer.c)
target_compile_options(consumer_c PRIVATE -Wall -Wextra -pedantic -Werror)
target_link_libraries(consumer_c PRIVATE nemo::nemo)
