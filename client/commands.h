#pragma once
// posecast-client subcommands. Each add_* registers one subcommand on the app;
// its callback stores the process exit code (CONVENTIONS.md 11) in `exit_code`.
#include <CLI/CLI.hpp>

namespace posecast::client {

void add_make_avatar_command(CLI::App& app, int& exit_code);
void add_info_command(CLI::App& app, int& exit_code);
void add_sample_command(CLI::App& app, int& exit_code);
// verify, watch, render.
void add_stream_commands(CLI::App& app, int& exit_code);
// vmc-send, vmc-dump.
void add_vmc_commands(CLI::App& app, int& exit_code);
// set, add-avatar, remove-avatar, reload (PROTOCOL.md §4).
void add_control_commands(CLI::App& app, int& exit_code);

}  // namespace posecast::client
