#pragma once
// The one place the library says something that is not an error (the packing cache's
// notes): to a sink an embedder set (nemo_log_set), else one line on stderr.
#include <string>

namespace nemo {

enum class LogLevel { info = 0, warning = 1, error = 2 };

// Receives each message: its level, the text (no prefix, no newline) and the user pointer
// given with it. Called on the thread that logs; may be called from several at once.
using LogSink = void (*)(int level, const char* text, void* user);

// Routes every later message to sink (process-wide); nullptr restores the default,
// "nemo-cpp: <text>" on stderr. A message already on its way on another thread may still
// reach the sink it was sent to.
void set_log_sink(LogSink sink, void* user);

void log(LogLevel level, const std::string& text);

}  // namespace nemo
