#pragma once
// One error type for the whole engine: a readable message plus the context
// (file, tensor, shape) that lets a user find what was wrong without a debugger.
#include <cstdint>
#include <span>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace nemo {

class Error : public std::runtime_error {
public:
    explicit Error(const std::string& what) : std::runtime_error(what) {}
};

// Formats a shape as "[2, 3, 4]".
std::string shape_str(std::span<const int64_t> shape);
inline std::string shape_str(const std::vector<int64_t>& shape) {
    return shape_str(std::span<const int64_t>(shape.data(), shape.size()));
}

// Text from a file (a damaged header, a parser's "last read" bytes) made safe to print:
// valid UTF-8 and printable ASCII pass, every other byte becomes \xNN, so a message never
// sends raw bytes or control sequences to the user's terminal.
std::string printable(std::string_view bytes);

namespace detail {
inline void append(std::ostringstream&) {}
template <class T, class... Rest>
void append(std::ostringstream& os, const T& v, const Rest&... rest) {
    os << v;
    append(os, rest...);
}
}  // namespace detail

// Builds a message from pieces: fail("file ", path, ": tensor ", name, " has shape ", s).
template <class... Args>
[[noreturn]] void fail(const Args&... args) {
    std::ostringstream os;
    detail::append(os, args...);
    throw Error(os.str());
}

}  // namespace nemo

// Checks a condition that depends on user input (files, shapes, arguments).
#define NEMO_CHECK(cond, ...)                      \
    do {                                           \
        if (!(cond)) ::nemo::fail(__VA_ARGS__);    \
    } while (0)
