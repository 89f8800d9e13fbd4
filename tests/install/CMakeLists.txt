# A user's project: finds the installed package and links nemo::nemo (tests/install/run.sh).
cmake_minimum_required(VERSION 3.25)
project(nemo_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
find_package(nemo CONFIG REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE nemo::nemo)
