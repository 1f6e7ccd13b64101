// Proto3 JSON in and out, with protobuf's own utilities and the project's one set of
// options: snake_case names as in the .proto, every field printed, unknown fields an error.
#pragma once

#include <string>

#include <google/protobuf/message.h>

namespace cathplan::proto {

/// Parses `text` into `message`. On failure returns false and says why in *error.
bool ParseJson(const std::string& text, google::protobuf::Message* message, std::string* error);

/// Prints `message` as JSON, every field present (zeros and false too), indented.
std::string PrintJson(const google::protobuf::Message& message, bool pretty = true);

}  // namespace cathplan::proto
