#include "cli/args.hpp"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "core/error.hpp"

namespace nemo::cli {

Args::Args(const std::string& command, const std::vector<OptionSpec>& specs, int argc,
           char** argv, int first)
    : command_(command) {
    auto find = [&](const std::string& name) -> const OptionSpec* {
        for (const OptionSpec& s : specs)
            if (s.name == name) return &s;
        return nullptr;
    };
    for (int i = first; i < argc; ++i) {
        std::string a = argv[i];
        if (a == "--help" || a == "-h") {
            help_ = true;
            continue;
        }
        if (a.size() > 2 && a.rfind("--", 0) == 0) {
            std::string name = a.substr(2), value;
            const size_t eq = name.find('=');
            const bool inline_value = eq != std::string::npos;
            if (inline_value) {
                value = name.substr(eq + 1);
                name = name.substr(0, eq);
            }
            const OptionSpec* spec = find(name);
            NEMO_CHECK(spec, "nemo ", command_, ": unknown option --", name, " (see nemo ",
                       command_, " --help)");
            if (spec->value.empty()) {
                NEMO_CHECK(!inline_value, "nemo ", command_, ": --", name, " takes no value");
                flags_[name] = true;
                continue;
            }
            if (!inline_value) {
                NEMO_CHECK(i + 1 < argc, "nemo ", command_, ": --", name, " needs a value (",
                           spec->value, ")");
                value = argv[++i];
            }
            if (spec->repeatable) {
                repeated_[name].push_back(value);
                continue;
            }
            NEMO_CHECK(!values_.count(name), "nemo ", command_, ": --", name, " given twice");
            values_[name] = value;
            continue;
        }
        positionals_.push_back(a);
    }
}

std::optional<std::string> Args::get(const std::string& name) const {
    auto it = values_.find(name);
    if (it == values_.end()) return std::nullopt;
    return it->second;
}

std::vector<std::string> Args::get_all(const std::string& name) const {
    auto it = repeated_.find(name);
    return it == repeated_.end() ? std::vector<std::string>{} : it->second;
}

std::string Args::require(const std::string& name) const {
    auto v = get(name);
    NEMO_CHECK(v.has_value(), "nemo ", command_, ": missing --", name, " (see nemo ", command_,
               " --help)");
    return *v;
}

double parse_double(const std::string& text, const std::string& what) {
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(text.c_str(), &end);
    NEMO_CHECK(!text.empty() && end && *end == '\0' && errno == 0 && std::isfinite(v), what,
               ": '", text, "' is not a finite number");
    return v;
}

int parse_int(const std::string& text, const std::string& what) {
    errno = 0;
    char* end = nullptr;
    const long v = std::strtol(text.c_str(), &end, 10);
    NEMO_CHECK(!text.empty() && end && *end == '\0' && errno == 0 && v >= INT32_MIN &&
                   v <= INT32_MAX,
               what, ": '", text, "' is not an integer");
    return int(v);
}

int Args::get_int(const std::string& name, int fallback) const {
    auto v = get(name);
    return v ? parse_int(*v, "nemo " + command_ + " --" + name) : fallback;
}

double Args::get_double(const std::string& name, double fallback) const {
    auto v = get(name);
    return v ? parse_double(*v, "nemo " + command_ + " --" + name) : fallback;
}

std::vector<double> parse_list(const std::string& text, size_t count, const std::string& command,
                               const std::string& name) {
    std::vector<double> out;
    std::stringstream ss(text);
    std::string item;
    while (std::getline(ss, item, ',')) out.push_back(parse_double(item, "nemo " + command + " --" + name));
    NEMO_CHECK(out.size() == count, "nemo ", command, ": --", name, " needs ", count,
               " comma-separated numbers, got '", text, "'");
    return out;
}

std::vector<double> Args::get_list(const std::string& name, size_t count) const {
    return parse_list(require(name), count, command_, name);
}

std::string options_help(const std::vector<OptionSpec>& specs) {
    std::ostringstream os;
    os << "Options:\n";
    for (const OptionSpec& s : specs) {
        std::string left = "  --" + s.name + (s.value.empty() ? "" : " " + s.value);
        if (left.size() < 30) left.resize(30, ' ');
        else left += "  ";
        os << left << s.help << "\n";
    }
    os << "  -h, --help                  show this help\n";
    return os.str();
}

}  // namespace nemo::cli
