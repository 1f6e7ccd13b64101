#include "planner/gnuplot.h"

#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <sstream>

namespace cathplan {
namespace {

// 'it'\''s' quoting for /bin/sh.
std::string Quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

}  // namespace

std::filesystem::path MakePlotDirectory(const std::string& tag) {
  std::error_code ec;
  const auto dir = std::filesystem::temp_directory_path() /
                   ("cathplan-" + tag + "-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir, ec);
  return dir;
}

bool RunGnuplot(const std::filesystem::path& dir, const std::string& script, std::string* why) {
  const auto script_path = dir / "plot.gp", log_path = dir / "gnuplot.log";
  std::ofstream(script_path) << script;
  const std::string cmd = "gnuplot " + Quote(script_path.string()) + " 2>" + Quote(log_path.string());
  const int rc = std::system(cmd.c_str());
  std::ostringstream log;
  log << std::ifstream(log_path).rdbuf();
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
  if (rc != 0) {
    *why = "gnuplot failed (is it installed? scripts/setup.sh installs gnuplot-nox): " + log.str();
    return false;
  }
  return true;
}

}  // namespace cathplan
