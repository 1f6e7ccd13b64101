// Shared pieces of the `cathplan` subcommands: exit codes and input reading.
#pragma once

#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "model/model.h"
#include "solver/equilibrium.h"

namespace cathplan::cli {

// interfaces.md § Command line.
inline constexpr int kExitOk = 0;
inline constexpr int kExitNotOk = 1;
inline constexpr int kExitBadInput = 2;

/// Thrown for bad input; main() prints it and exits 2.
struct BadInput : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// A model file or bundled model name, validated.
void LoadModelOrThrow(const std::string& path_or_name, v1::Model* proto, Model* model);

/// A list of numbers given on the command line, checked for count and finiteness.
VectorXd CheckedList(const std::vector<double>& values, int expected, const std::string& flag);

/// --start: a JSON file with either an Equilibrium message (its theta) or a bare list.
VectorXd ReadStartTheta(const std::string& path, int expected);

std::string ReadFile(const std::string& path);

int ExitCodeFor(Status status);

/// Via points from a CSV (the plan command's --via format), in the model's chart.
/// Writes `text` to `path`; BadInput naming `flag` when it cannot.
void WriteFileOrThrow(const std::string& path, const std::string& text, const std::string& flag);

/// A result message as JSON to `out_path` (standard output when empty) and, when `csv_path`
/// is given, `csv_text` there: the --out / --csv pair of plan, replay and track.
void WriteResult(const google::protobuf::Message& result, const std::string& out_path,
                 const std::string& csv_path, const std::string& csv_text);

std::vector<Eigen::Vector2d> ReadViaPoints(const std::string& path, const Model& model);

}  // namespace cathplan::cli
