#include "proto/json.h"

#include <google/protobuf/util/json_util.h>

namespace cathplan::proto {

bool ParseJson(const std::string& text, google::protobuf::Message* message, std::string* error) {
  if (text.find_first_not_of(" \t\r\n") == std::string::npos) {
    *error = "the JSON document is empty";
    return false;
  }
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto status = google::protobuf::util::JsonStringToMessage(text, message, options);
  if (!status.ok()) {
    *error = "not a valid " + message->GetDescriptor()->name() +
             " JSON document: " + std::string(status.message());
    return false;
  }
  return true;
}

std::string PrintJson(const google::protobuf::Message& message, bool pretty) {
  google::protobuf::util::JsonPrintOptions options;
  options.add_whitespace = pretty;
  options.always_print_primitive_fields = true;
  options.preserve_proto_field_names = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(message, &out, options);
  return out;
}

}  // namespace cathplan::proto
