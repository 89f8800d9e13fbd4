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
    // The sink runs outside the lock: one that waits on a lock of its own (Python's GIL)
    // cannot deadlock against a thread that logs while holding that lock.
    LogSink fn;
    void* user;
    {
        const std::lock_guard lock(sink_mutex);
        fn = sink_fn;
        user = sink_user;
    }
    if (fn)
        fn(int(level), text.c_str(), user);
    else
        std::fprintf(stderr, "nemo-cpp: %s\n", text.c_str());  // one write: lines stay whole
}

}  // namespace nemo
