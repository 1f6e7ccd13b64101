#include "cli/cli_common.h"

#include <cmath>
#include <fstream>
#include <iostream>
#include <sstream>

#include <google/protobuf/struct.pb.h>

#include "model/model_io.h"
#include "proto/json.h"

namespace cathplan::cli {

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw BadInput("cannot read file '" + path + "'");
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void LoadModelOrThrow(const std::string& path_or_name, v1::Model* proto, Model* model) {
  std::string error;
  if (!LoadModel(path_or_name, proto, model, &error)) throw BadInput(error);
}

VectorXd CheckedList(const std::vector<double>& values, int expected, const std::string& flag) {
  if (static_cast<int>(values.size()) != expected) {
    throw BadInput(flag + " must have " + std::to_string(expected) + " numbers (3 per actuator), got " +
                   std::to_string(values.size()));
  }
  VectorXd v(expected);
  for (int i = 0; i < expected; ++i) {
    if (!std::isfinite(values[i])) {
      throw BadInput(flag + "[" + std::to_string(i) + "] must be a finite number");
    }
    v[i] = values[i];
  }
  return v;
}

VectorXd ReadStartTheta(const std::string& path, int expected) {
  const std::string text = ReadFile(path);
  std::vector<double> values;
  v1::Equilibrium eq;
  std::string error;
  if (proto::ParseJson(text, &eq, &error)) {
    values.assign(eq.theta().begin(), eq.theta().end());
  } else {
    google::protobuf::ListValue list;
    std::string error2;
    if (!proto::ParseJson(text, &list, &error2)) {
      throw BadInput("--start " + path + ": expected an Equilibrium JSON document or a list of numbers (" +
                     error + ")");
    }
    for (const auto& v : list.values()) {
      if (!v.has_number_value()) throw BadInput("--start " + path + ": every entry must be a number");
      values.push_back(v.number_value());
    }
  }
  if (static_cast<int>(values.size()) != expected) {
    throw BadInput("--start " + path + ": theta must have 3 x joints = " + std::to_string(expected) +
                   " numbers, got " + std::to_string(values.size()));
  }
  VectorXd theta(expected);
  for (int i = 0; i < expected; ++i) {
    if (!std::isfinite(values[i])) throw BadInput("--start: theta[" + std::to_string(i) + "] must be finite");
    theta[i] = values[i];
  }
  return theta;
}

int ExitCodeFor(Status status) {
  switch (status) {
    case Status::kOk: return kExitOk;
    case Status::kInvalidModel:
    case Status::kInvalidRequest: return kExitBadInput;
    default: return kExitNotOk;
  }
}

void WriteFileOrThrow(const std::string& path, const std::string& text, const std::string& flag) {
  std::ofstream f(path);
  if (!(f << text)) throw BadInput(flag + ": cannot write '" + path + "'");
}

void WriteResult(const google::protobuf::Message& result, const std::string& out_path,
                 const std::string& csv_path, const std::string& csv_text) {
  const std::string json = proto::PrintJson(result);
  if (out_path.empty()) {
    std::cout << json << std::endl;
  } else {
    WriteFileOrThrow(out_path, json + "\n", "--out");
  }
  if (!csv_path.empty()) WriteFileOrThrow(csv_path, csv_text, "--csv");
}

}  // namespace cathplan::cli
