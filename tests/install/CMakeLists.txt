# A user's C++ project: finds the installed package and links nemo::nemo (tests/install/run.sh).
cmake_minimum_required(VERSION 3.25)
project(nemo_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(nemo CONFIG REQUIRED)
add_executable(consumer_cpp consumer.cpp)
target_link_libraries(consumer_cpp PRIVATE nemo::nemo)
