# The C++ example against an installed HRMap library (scripts/install-capi PREFIX):
#     cmake -S capi/examples/cpp -B build -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(hrmap_example LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HRMAP REQUIRED IMPORTED_TARGET hrmap)
add_executable(hrmap_example main.cpp)
target_compile_options(hrmap_example PRIVATE -Wall -Wextra -Werror)
target_link_libraries(hrmap_example PRIVATE PkgConfig::HRMAP)
set_target_properties(hrmap_example PROPERTIES BUILD_RPATH "${HRMAP_LIBRARY_DIRS}")
