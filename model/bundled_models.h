// Models built into the binary (models/*.json, embedded by CMake at build time).
#pragma once

#include <vector>

namespace cathplan {

struct BundledModel {
  const char* name;
  const char* json;
};

const std::vector<BundledModel>& BundledModels();

}  // namespace cathplan
