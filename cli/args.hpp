#pragma once
// A small command-line parser for the nemo subcommands: --name value, --name=value,
// boolean --flags, positionals. Every mistake is a nemo::Error with one clear line.
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace nemo::cli {

struct OptionSpec {
    std::string name;   // without the leading "--"
    std::string value;  // metavariable shown in --help; empty for a boolean flag
    std::string help;
    bool repeatable = false;  // may be given several times (Args::get_all)
};

class Args {
public:
    // Parses argv[first..argc) against `specs`; "--help"/"-h" sets help().
    Args(const std::string& command, const std::vector<OptionSpec>& specs, int argc,
         char** argv, int first);

    bool help() const { return help_; }
    const std::string& command() const { return command_; }
    bool flag(const std::string& name) const { return flags_.count(name) > 0; }
    std::optional<std::string> get(const std::string& name) const;
    std::string require(const std::string& name) const;
    // Every value of a repeatable option, in the order given.
    std::vector<std::string> get_all(const std::string& name) const;
    int get_int(const std::string& name, int fallback) const;
    double get_double(const std::string& name, double fallback) const;
    // Comma-separated numbers, exactly `count` of them ("fx,fy,cx,cy").
    std::vector<double> get_list(const std::string& name, size_t count) const;
    const std::vector<std::string>& positionals() const { return positionals_; }

private:
    std::string command_;
    bool help_ = false;
    std::map<std::string, std::string> values_;
    std::map<std::string, std::vector<std::string>> repeated_;
    std::map<std::string, bool> flags_;
    std::vector<std::string> positionals_;
};

// "Options:" block of a --help text.
std::string options_help(const std::vector<OptionSpec>& specs);

double parse_double(const std::string& text, const std::string& what);
int parse_int(const std::string& text, const std::string& what);
// Comma-separated finite numbers, exactly `count` of them: the value of `nemo command --name`.
std::vector<double> parse_list(const std::string& text, size_t count, const std::string& command,
                               const std::string& name);

}  // namespace nemo::cli
