#include "core/log.hpp"

#include <cstdio>
#include <mutex>

namespace nemo {

namespace {
std::mutex sink_mutex;  // a sink and its user pointer change together
LogSink sink_fn = nullptr;
void* sink_user = nullptr;
}  // namespace

void set_log_sink(LogSink sink, void* user) {
    const std::lock_guard lock(sink_mutex);
    sink_fn = sink;
    sink_user = user;
}

void log(LogLevel level, const std::string& text) {
    const std::lock_guard lock(sink_mutex);  // also keeps lines from two threads apart
    if (sink_fn)
        sink_fn(int(level), text.c_str(), sink_user);
    else
        std::fprintf(stderr, "nemo-cpp: %s\n", text.c_str());
}

}  // namespace nemo
