#pragma once
// Where `nemo track` writes its JSON lines so that another process reads them as they
// happen: stdout ("-"), or a file opened for append on the first line. Each line goes out
// in one write(2) on an O_APPEND descriptor, so a reader tailing the file never sees half
// a line and a killed run keeps every line it finished (nothing is buffered in-process).
#include <string>

namespace nemo::cli {

class JsonlSink {
public:
    explicit JsonlSink(std::string path);  // "-" for stdout; nothing is opened yet
    ~JsonlSink();
    JsonlSink(const JsonlSink&) = delete;
    JsonlSink& operator=(const JsonlSink&) = delete;

    // Writes `line` (which ends in '\n') whole. Returns false when stdout's reader has
    // gone (EPIPE: the caller stops); throws naming the file on any other failure.
    bool write_line(const std::string& line);
    // fsync()s a file (lines already reached the kernel; this survives power loss too).
    void finish();
    const std::string& name() const { return name_; }

private:
    std::string path_, name_;
    int fd_ = -1;
};

}  // namespace nemo::cli
