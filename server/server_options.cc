#include "server/server_options.h"

namespace cathplan::server {

bool ServerOptions::IsValid(std::string* why) const {
  auto positive = [&](int value, const char* flag) {
    if (value >= 1) return true;
    *why = std::string(flag) + " must be >= 1 (it is " + std::to_string(value) + ")";
    return false;
  };
  if (listen.empty()) {
    *why = "--listen must be host:port";
    return false;
  }
  if (!positive(max_joints, "--max-joints") || !positive(max_actuators, "--max-actuators") ||
      !positive(max_forces, "--max-forces") || !positive(max_via_points, "--max-via-points") ||
      !positive(max_steps, "--max-steps") || !positive(max_batch, "--max-batch") ||
      !positive(max_models, "--max-models") || !positive(plan_progress_every, "--plan-progress-every") ||
      !positive(max_mesh_triangles, "--max-mesh-triangles") ||
      !positive(max_contact_points, "--max-contact-points")) {
    return false;
  }
  if (max_message_bytes < 1024) {
    *why = "--max-message-bytes must be >= 1024";
    return false;
  }
  // The synchronous server needs a polling thread beside the ones that run requests.
  if (max_threads < 2) {
    *why = "--max-threads must be >= 2 (one of them polls for requests)";
    return false;
  }
  // Bounded so that a time point this far ahead cannot overflow (about 116 days).
  constexpr double kLongest = 1e7;
  if (!(default_deadline_seconds > 0.0 && default_deadline_seconds <= kLongest)) {
    *why = "--deadline must be a number of seconds in (0, 1e7]";
    return false;
  }
  if (!(shutdown_grace_seconds >= 0.0 && shutdown_grace_seconds <= kLongest)) {
    *why = "--shutdown-grace must be a number of seconds in [0, 1e7]";
    return false;
  }
  if (tls_cert.empty() != tls_key.empty()) {
    *why = tls_cert.empty() ? "--tls-key needs --tls-cert" : "--tls-cert needs --tls-key";
    return false;
  }
  if (!tls_client_ca.empty() && tls_cert.empty()) {
    *why = "--tls-client-ca (mutual TLS) needs --tls-cert and --tls-key";
    return false;
  }
  if (!positive(token_max_in_flight, "--token-max-in-flight") || !positive(token_max_models, "--token-max-models")) {
    return false;
  }
  // One token must leave a thread for the others (one of the threads polls).
  if (!token_file.empty() && token_max_in_flight > max_threads - 2) {
    *why = "--token-max-in-flight (" + std::to_string(token_max_in_flight) + ") must be at most --max-threads - 2 (" +
           std::to_string(max_threads - 2) + "), so that one token cannot hold every thread";
    return false;
  }
  return true;
}

std::string MissingSecurity(const ServerOptions& o) {
  if (IsLoopback(o.listen)) return {};
  std::string missing;
  if (o.tls_cert.empty() || o.tls_key.empty()) missing = "TLS (--tls-cert, --tls-key)";
  if (o.token_file.empty()) missing += (missing.empty() ? "" : " and ") + std::string("tokens (--token-file)");
  return missing;
}

bool IsLoopback(const std::string& listen) {
  const size_t colon = listen.rfind(':');
  const std::string host = colon == std::string::npos ? listen : listen.substr(0, colon);
  if (listen.rfind("unix:", 0) == 0 || listen.rfind("unix-abstract:", 0) == 0) return true;
  return host == "localhost" || host == "[::1]" || host.rfind("127.", 0) == 0 ||
         host.rfind("ipv4:127.", 0) == 0 || host == "ipv6:[::1]";
}

std::string ModelLimitError(const ServerOptions& o, const v1::Model& model, const std::string& field) {
  auto over = [&](const std::string& what, int count, int limit, const char* flag) {
    return field + "." + what + " has " + std::to_string(count) +
           " entries, more than this server's limit of " + std::to_string(limit) + " (" + flag + ")";
  };
  if (model.joints_size() > o.max_joints) return over("joints", model.joints_size(), o.max_joints, "--max-joints");
  if (model.links_size() > o.max_joints + 1) {
    return over("links", model.links_size(), o.max_joints + 1, "--max-joints + 1");
  }
  if (model.actuators_size() > o.max_actuators) {
    return over("actuators", model.actuators_size(), o.max_actuators, "--max-actuators");
  }
  if (model.forces_size() > o.max_forces) return over("forces", model.forces_size(), o.max_forces, "--max-forces");
  if (model.surface().contacts() == "body") {
    // contact.md: the tip, joints 2..n and link_samples points in every link 1..n.
    const int64_t points = static_cast<int64_t>(model.joints_size()) * (1 + int64_t{model.surface().link_samples()});
    if (points > o.max_contact_points) {
      return field + ".surface has " + std::to_string(points) + " contact points (" +
             std::to_string(model.joints_size()) + " joints x (1 + link_samples " +
             std::to_string(model.surface().link_samples()) + ")), more than this server's limit of " +
             std::to_string(o.max_contact_points) + " (--max-contact-points)";
    }
  }
  if (model.surface().has_mesh()) {
    const v1::Mesh& mesh = model.surface().mesh();
    const std::string at = field + ".surface.mesh.";
    if (mesh.faces_size() / 3 > o.max_mesh_triangles) {
      return at + "faces has " + std::to_string(mesh.faces_size() / 3) +
             " triangles, more than this server's limit of " + std::to_string(o.max_mesh_triangles) +
             " (--max-mesh-triangles)";
    }
    // A closed mesh has about half as many vertices as triangles; three times is generous.
    if (mesh.vertices_size() / 3 > 3 * o.max_mesh_triangles) {
      return at + "vertices has " + std::to_string(mesh.vertices_size() / 3) +
             " vertices, more than this server's limit of 3 x " + std::to_string(o.max_mesh_triangles) +
             " (--max-mesh-triangles)";
    }
  }
  return {};
}

}  // namespace cathplan::server
