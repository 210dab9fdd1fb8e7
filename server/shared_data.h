#pragma once
// Where the server's shared files are: the browser viewer (web/) and the
// example scenes (scenes/), laid out alike in both places it looks:
//  * installed: <prefix>/share/posecast, found from the running binary's own
//    path (<prefix>/bin/posecast-server), so a package under /usr and a
//    `cmake --install build --prefix P` tree anywhere both find their files;
//  * otherwise (a build tree): the source tree it was built from, whose path
//    is baked in at build time.
// Use it for defaults only (the web root, say); an option given on the
// command line wins.
#include <filesystem>

namespace posecast::server {

std::filesystem::path shared_data_dir();
// The same decision for an executable at `exe`: exe's ../share/posecast when
// that is a directory, else `source_dir`.
std::filesystem::path shared_data_dir_for(const std::filesystem::path& exe, const std::filesystem::path& source_dir);

}  // namespace posecast::server
