#pragma once
// The nemo subcommands; each gets the full argv (argv[1] is its name) and returns the
// exit status. Errors are thrown as nemo::Error and printed by main.

namespace nemo::cli {

int cmd_info(int argc, char** argv);
int cmd_pack(int argc, char** argv);
int cmd_encode(int argc, char** argv);
int cmd_decode(int argc, char** argv);
int cmd_pose(int argc, char** argv);
int cmd_detect(int argc, char** argv);
int cmd_reconstruct(int argc, char** argv);
int cmd_merge(int argc, char** argv);
int cmd_transform(int argc, char** argv);
int cmd_track(int argc, char** argv);
int cmd_bop(int argc, char** argv);
int cmd_compare_precision(int argc, char** argv);

}  // namespace nemo::cli
