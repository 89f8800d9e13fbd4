// nemo_cpp._core's in-process runs of nemo's own commands, for nemo_cpp.distributed (Dask
// workers): nemo encode as it is, and nemo bop in its pieces (cli/bop_job.hpp), so that a
// catalogue's NeMOs and a sharded BOP run's files are the command's by construction. The
// model of each weights file is loaded once per process (cli/common.hpp, open_model).
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <tuple>
#include <vector>

#include "cli/bop_job.hpp"
#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "model.hpp"

namespace py = pybind11;
namespace cli = nemo::cli;

namespace {

// argv of `nemo COMMAND args...` (the commands parse from argv[2]).
struct Argv {
    std::vector<std::string> words;
    std::vector<char*> pointers;
    Argv(const std::string& command, const std::vector<std::string>& args) : words{"nemo", command} {
        words.insert(words.end(), args.begin(), args.end());
        for (std::string& w : words) pointers.push_back(w.data());
    }
    int argc() { return int(pointers.size()); }
    char** argv() { return pointers.data(); }
};

// One image's result as plain Python values (picklable, for Dask): CSV lines, failures and
// detections as JSON text.
using ImageResult = std::tuple<std::string, std::string, std::string>;

class PyBopJob {
public:
    explicit PyBopJob(const std::vector<std::string>& args) : argv_("bop", args) {
        const cli::Args a("bop", cli::BopJob::specs(), argv_.argc(), argv_.argv(), 2);
        NEMO_CHECK(!a.help(), "nemo bop --help is the command's, not a job's");
        job_ = std::make_unique<cli::BopJob>(a, cli::start(a));
    }
    std::vector<std::pair<int, int>> images() const {
        std::vector<std::pair<int, int>> v;
        for (size_t i = 0; i < job_->size(); ++i) v.push_back(job_->image(i));
        return v;
    }
    ImageResult run(size_t i) const {
        const cli::BopImageResult r = job_->run(i);
        return {r.csv, r.fails.dump(), r.dets.dump()};
    }
    std::string write(const std::vector<ImageResult>& results) const {
        std::vector<cli::BopImageResult> all;
        for (const auto& [csv, fails, dets] : results)
            all.push_back({csv, cli::parse_json_text(fails, "BOP result", "failures"),
                           cli::parse_json_text(dets, "BOP result", "detections")});
        return job_->write(all);
    }

private:
    Argv argv_;
    std::unique_ptr<cli::BopJob> job_;
};

}  // namespace

namespace nemo_py {

void bind_cli_jobs(py::module_& m) {
    // The commands' errors (nemo::Error: one line naming the file or option).
    py::register_exception<nemo::Error>(m, "CommandError", PyExc_RuntimeError);
    m.def(
        "cli_encode",
        [](const std::vector<std::string>& args) {
            Argv argv("encode", args);
            py::gil_scoped_release release;
            const int status = cli::cmd_encode(argv.argc(), argv.argv());
            NEMO_CHECK(status == 0, "nemo encode exited with status ", status);
        },
        py::arg("args"),
        "Runs `nemo encode ARGS...` in this process (the model of each weights file loaded "
        "once per process); raises CommandError with the command's message");
    m.def(
        "cli_model_identity",
        [](const std::vector<std::string>& args) {
            Argv argv("encode", args);
            const cli::Args a("encode", cli::with_common({{"weights", "W", ""}}), argv.argc(), argv.argv(), 2);
            py::gil_scoped_release release;
            return cli::open_model(a, cli::start(a)).info().identity;
        },
        py::arg("args"),
        "The identity (what its NeMOs record) of the model that nemo encode ARGS (--weights, "
        "--precision, --threads, --quiet) opens");
    py::class_<PyBopJob>(m, "BopJob",
                         "nemo bop ARGS in pieces: images (scene_id, im_id) in the targets' order, "
                         "run(i) -> one image's (csv, failures JSON, detections JSON), write(results "
                         "of every image, in order) -> the command's files and summary line")
        .def(py::init([](const std::vector<std::string>& args) {
                 py::gil_scoped_release release;
                 return std::make_unique<PyBopJob>(args);
             }),
             py::arg("args"))
        .def_property_readonly("images", &PyBopJob::images)
        .def("run", &PyBopJob::run, py::arg("i"), py::call_guard<py::gil_scoped_release>())
        .def("write", &PyBopJob::write, py::arg("results"), py::call_guard<py::gil_scoped_release>());
}

}  // namespace nemo_py
