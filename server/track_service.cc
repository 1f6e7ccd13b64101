#include "server/track_service.h"

#include <chrono>
#include <cmath>
#include <vector>

#include "model/model_io.h"
#include "planner/plan_output.h"
#include "solver/proto_conversions.h"
#include "tracking/controller.h"
#include "tracking/settle.h"
#include "tracking/track.h"

namespace cathplan::server {
namespace {

using Clock = std::chrono::steady_clock;

grpc::Status Invalid(const std::string& message) {
  return {grpc::StatusCode::INVALID_ARGUMENT, message};
}

void AddVec(google::protobuf::RepeatedField<double>* f, const Vec3& v) {
  for (int i = 0; i < 3; ++i) f->Add(v[i]);
}

void SetPoint(const Eigen::Vector2d& y, v1::Point2* p) {
  p->set_y1(y[0]);
  p->set_y2(y[1]);
}

bool FiniteNonNegative(double x) { return x >= 0.0 && std::isfinite(x); }

// A session: the nominal model (the controller holds it by reference), the path, the
// options, and the controller's state. Counted while it exists.
struct Session {
  explicit Session(std::atomic<int>* open_sessions) : counter(open_sessions) { counter->fetch_add(1); }
  ~Session() { counter->fetch_sub(1); }
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  std::atomic<int>* counter;
  std::shared_ptr<const Model> model;
  std::vector<Eigen::Vector2d> via;
  VectorXd u0;
  TrackingOptions options;
  TrackingController controller;
  // The settle (TrackOpen.settle): the plant's model of a simulated positioning, or the
  // currents the plant was positioned under; then the approach's currents, one a step.
  bool settle = false;
  int settle_iterations = 0;
  std::shared_ptr<const Model> settle_plant;
  VectorXd settle_currents;
  std::vector<VectorXd> approach;

  int settle_steps() const { return settle ? static_cast<int>(approach.size()) + settle_iterations : 0; }
  /// The measurements the session takes: the settle's, then the controller's run.
  int total_steps() const { return settle_steps() + controller.num_steps() - controller.first_step(); }
  v1::TrackPhase PhaseOf(int r) const {
    if (r < static_cast<int>(approach.size())) return v1::TRACK_PHASE_SETTLE_APPROACH;
    return r < settle_steps() ? v1::TRACK_PHASE_SETTLE_POSITIONING : v1::TRACK_PHASE_RUN;
  }
};

// The via points of a TrackOpen: the plan's, or a named trajectory as `cathplan track`
// makes it (spacing 2 sigma).
grpc::Status ReadPath(const ServerOptions& limits, const v1::TrackOpen& open, double step,
                      std::vector<Eigen::Vector2d>* via) {
  const auto& points = open.plan().via_points();
  auto over = [&](size_t count) {
    return Invalid("open: the path has " + std::to_string(count) + " via points, more than this server's limit of " +
                   std::to_string(limits.max_via_points) + " (--max-via-points)");
  };
  if (open.trajectory().empty()) {
    if (points.empty()) return Invalid("open.plan.via_points must not be empty (or name open.trajectory)");
    if (points.size() > limits.max_via_points) return over(points.size());
    for (int i = 0; i < points.size(); ++i) {
      const v1::Point2& p = points[i];
      if (!std::isfinite(p.y1()) || !std::isfinite(p.y2())) {
        return Invalid("open.plan.via_points[" + std::to_string(i) + "] must be finite (y1, y2 in metres)");
      }
      via->emplace_back(p.y1(), p.y2());
    }
    return grpc::Status::OK;
  }
  if (!points.empty()) return Invalid("give open.trajectory or open.plan.via_points, not both");
  Eigen::Vector2d center = DefaultTrajectoryCenter();
  if (open.has_center()) center = {open.center().y1(), open.center().y2()};
  if (!center.allFinite()) return Invalid("open.center must be finite (y1, y2 in metres)");
  const double size = open.size() != 0.0 ? open.size() : kDefaultTrajectorySize;
  if (!(size > 0.0) || !std::isfinite(size)) return Invalid("open.size must be a finite number > 0 (m; 0: the default)");
  // Every path has at least size / (2 sigma) points: refuse before making millions.
  if (size / (2.0 * step) > limits.max_via_points) return over(static_cast<size_t>(std::min(1e18, size / (2.0 * step))));
  *via = Trajectory(open.trajectory(), center, size, 2.0 * step);
  if (via->empty()) {
    return Invalid("open.trajectory '" + open.trajectory().substr(0, 32) +
                   "' is not one of circle, rectangle, rhomboid, star, figure-eight");
  }
  if (via->size() > static_cast<size_t>(limits.max_via_points)) return over(via->size());
  return grpc::Status::OK;
}

// The controller's options of a TrackOpen: a field left out reads as TrackingOptions'
// default; then the server's limits and every rule.
grpc::Status ReadOptions(const ServerOptions& limits, const v1::TrackOpen& open, int num_currents,
                         TrackingOptions* out) {
  TrackingOptions o;
  std::string why;
  if (!FromProto(open.plan(), &o.plan, &why)) return Invalid("open.plan." + why);
  const v1::PlanRequest& plan = open.plan();
  if (plan.max_steps() > static_cast<uint32_t>(limits.max_steps)) {
    return Invalid("open.plan.max_steps = " + std::to_string(plan.max_steps()) +
                   " is more than this server's limit of " + std::to_string(limits.max_steps) + " (--max-steps)");
  }
  if (plan.max_steps() == 0) o.plan.max_steps = std::min(o.plan.max_steps, limits.max_steps);
  if (!o.plan.IsValid(&why)) return Invalid("open.plan." + why);
  if (open.has_gain()) o.gain = open.gain();
  if (open.delay() > 1000) return Invalid("open.delay = " + std::to_string(open.delay()) + " must be at most 1000 steps");
  o.delay = static_cast<int>(open.delay());
  o.compensate_delay = !open.no_delay_compensation();
  if (open.has_measurement_noise()) o.measurement_noise = open.measurement_noise();
  if (open.has_bias_walk()) o.bias_walk = open.bias_walk();
  if (open.has_bias_walk_per_motion()) o.bias_walk_per_motion = open.bias_walk_per_motion();
  o.estimate_bias = !open.no_bias_filter();
  o.max_correction = open.max_correction();
  if (open.has_along_share()) o.along_share = open.along_share();
  if (!(o.along_share >= 0.0 && o.along_share <= 1.0)) return Invalid("open.along_share must lie in [0, 1]");
  o.open_loop = open.open_loop();
  o.keep_model_contact = open.keep_model_contact();
  if (open.horizon() > 100) return Invalid("open.horizon = " + std::to_string(open.horizon()) + " must be at most 100 steps");
  o.horizon = static_cast<int>(open.horizon());
  if (o.horizon * num_currents > kMaxTrackHorizonUnknowns) {
    return Invalid("open.horizon = " + std::to_string(o.horizon) + " steps of " + std::to_string(num_currents) +
                   " currents is more than this server's limit of " + std::to_string(kMaxTrackHorizonUnknowns) +
                   " unknowns a horizon solve");
  }
  if (open.has_horizon_smoothing()) o.horizon_smoothing = open.horizon_smoothing();
  if (open.horizon_iterations() > static_cast<uint32_t>(kMaxTrackHorizonIterations)) {
    return Invalid("open.horizon_iterations = " + std::to_string(open.horizon_iterations()) +
                   " is more than this server's limit of " + std::to_string(kMaxTrackHorizonIterations));
  }
  if (open.horizon_iterations() != 0) o.horizon_iterations = static_cast<int>(open.horizon_iterations());
  if (!FiniteNonNegative(o.max_correction)) return Invalid("open.max_correction must be a finite number >= 0 (m)");
  o.task_space = open.task_space();
  o.hold_force = open.hold_force();
  if (o.hold_force && !o.task_space) return Invalid("open.hold_force needs open.task_space (the task-space law's force estimate)");
  if (o.task_space && o.horizon > 0) {
    return Invalid("open.task_space is a one-step law: open.horizon must be 0 with it (got " + std::to_string(o.horizon) + ")");
  }
  o.estimate_jacobian = open.estimate_jacobian();
  o.estimate_normal = open.estimate_normal();
  o.press_margin = open.press_margin();
  if (!FiniteNonNegative(o.press_margin)) return Invalid("open.press_margin must be a finite number >= 0 (m; 0: no floor)");
  o.press_only_before_path = open.press_only_before_path();
  if (!o.IsValid(&why)) return Invalid("open." + why);
  *out = o;
  return grpc::Status::OK;
}

// The settle of a TrackOpen (after its options): where the positioning comes from.
grpc::Status ReadSettle(const TrackCall& call, const v1::TrackOpen& open, Session* session) {
  const v1::TrackSettle& settle = open.settle();
  const TrackingOptions& o = session->options;
  if (!o.task_space && !o.open_loop) {
    return Invalid("open.settle needs open.task_space or open.open_loop (the run then starts on the path)");
  }
  if (settle.iterations() > 1000) {
    return Invalid("open.settle.iterations = " + std::to_string(settle.iterations()) + " must be at most 1000 steps");
  }
  if (settle.iterations() > 0 && !o.task_space) {
    return Invalid("open.settle.iterations needs open.task_space (the positioning runs the task-space law)");
  }
  const bool simulated = settle.has_plant() || !settle.plant_id().empty();
  if (!settle.currents().empty() && simulated) {
    return Invalid("open.settle: give currents (the plant already positioned) or plant / plant_id (the positioning "
                   "simulated), not both");
  }
  if (settle.has_plant() && !settle.plant_id().empty()) return Invalid("open.settle: give plant or plant_id, not both");
  const Model& nominal = *session->model;
  std::string why;
  if (!settle.currents().empty()) {
    if (!CheckVector(settle.currents(), nominal.num_currents(), "open.settle.currents", &why)) return Invalid(why);
    session->settle_currents = ToVector(settle.currents());
  } else if (simulated) {
    grpc::Status s = call.resolve_model(settle.has_plant(), settle.plant(), settle.plant_id(), &session->settle_plant);
    if (!s.ok()) {
      return s.error_code() == grpc::StatusCode::INVALID_ARGUMENT ? Invalid("open.settle.plant: " + s.error_message()) : s;
    }
    if (!SameLayout(nominal, *session->settle_plant, &why)) return Invalid("open.settle.plant: " + why);
  } else {
    return Invalid("open.settle needs currents (the plant already at via point 0) or plant / plant_id (the "
                   "positioning simulated on that model)");
  }
  session->settle = true;
  session->settle_iterations = static_cast<int>(settle.iterations());
  return grpc::Status::OK;
}

// The settle's start after the nominal plan: the approach (Algorithm 1 on the simulated
// plant, as RunTrack's settle), and the controller started on the path. False with *why
// and *status when the positioning cannot reach via point 0.
bool StartSettle(Session* session, const PlanCallback& callback, std::string* why, Status* status) {
  VectorXd on_path = session->settle_currents;
  if (session->settle_plant) {
    std::vector<Eigen::Vector2d> via_plant;
    if (!ViaInPlantChart(*session->model, *session->settle_plant, session->via, &via_plant, why)) {
      *why = "the settle: the via points on the plant's surface: " + *why;
      *status = Status::kInvalidRequest;
      return false;
    }
    const PlanResult oracle = PlanPath(*session->settle_plant, session->u0, via_plant, session->options.plan, callback);
    if (oracle.first_path_step < 0) {
      *why = "the settle: Algorithm 1 on the plant itself does not bring its tip to via point 0 (" +
             std::string(StatusName(oracle.status)) + ": " + oracle.message + ")";
      *status = Status::kUnreachable;
      return false;
    }
    for (int s = 1; s <= oracle.first_path_step; ++s) session->approach.push_back(oracle.steps[s].currents);
    on_path = oracle.steps[oracle.first_path_step].currents;
  }
  if (!session->controller.StartOnPath(on_path, why)) {
    *why = "the settle: " + *why;
    *status = Status::kUnreachable;
    return false;
  }
  return true;
}

// Opens the session of a TrackOpen: the model, the path, the start currents, the options.
grpc::Status ReadOpen(const ServerOptions& limits, const TrackCall& call, const v1::TrackOpen& open,
                      Session* session) {
  if (!open.has_plan()) {
    return Invalid("open.plan is required (the nominal model or model_id, the path, the planner's options)");
  }
  const v1::PlanRequest& plan = open.plan();
  grpc::Status s = call.resolve_model(plan.has_model(), plan.model(), plan.model_id(), &session->model);
  if (!s.ok()) {
    return s.error_code() == grpc::StatusCode::INVALID_ARGUMENT ? Invalid("open.plan: " + s.error_message()) : s;
  }
  const Model& model = *session->model;
  if (!model.has_surface() || !model.chart) {
    return Invalid("open.plan: the nominal model needs a surface with a chart to track on");
  }
  if (!(s = ReadOptions(limits, open, model.num_currents(), &session->options)).ok()) return s;
  if (!(s = ReadPath(limits, open, session->options.plan.step, &session->via)).ok()) return s;
  std::string why;
  if (plan.start_currents().empty()) {
    session->u0 = VectorXd::Zero(model.num_currents());
  } else if (!CheckVector(plan.start_currents(), model.num_currents(), "open.plan.start_currents", &why)) {
    return Invalid(why);
  } else {
    session->u0 = ToVector(plan.start_currents());
  }
  return open.has_settle() ? ReadSettle(call, open, session) : grpc::Status::OK;
}

void FillStarted(const Session& session, double plan_seconds, v1::TrackStarted* out) {
  const TrackingController& c = session.controller;
  out->set_status(v1::STATUS_OK);
  out->set_num_steps(static_cast<uint32_t>(session.total_steps()));
  out->set_settle_steps(static_cast<uint32_t>(session.settle_steps()));
  out->set_phase(session.PhaseOf(0));
  out->set_first_path_step(session.settle ? session.settle_steps() : c.plan().first_path_step);
  for (const Eigen::Vector2d& y : session.via) SetPoint(y, out->add_via_points());
  // The plant starts at u_0, or where the operator positioned it.
  const VectorXd& u0 = session.settle_currents.size() ? session.settle_currents : session.u0;
  for (int i = 0; i < u0.size(); ++i) out->add_start_currents(u0[i]);
  const SurfaceChart& chart = *session.model->chart;
  AddVec(out->mutable_chart_origin(), chart.origin);
  AddVec(out->mutable_chart_e1(), chart.e1);
  AddVec(out->mutable_chart_e2(), chart.e2);
  out->set_plan_seconds(plan_seconds);
  out->set_sigma(session.options.plan.step);
  // A run settled in no step starts on the path (RunTrack's record of step 0).
  const int k = session.settle && session.settle_steps() == 0 ? c.first_step() : 0;
  SetPoint(c.plan().steps[k].surface, out->mutable_start_desired());
}

// A measurement's fields, checked. *tip null: none arrived this step.
grpc::Status ReadMeasurement(const v1::TrackMeasurement& m, int step, Vec3* tip, bool* has_tip) {
  if (m.has_step() && m.step() != static_cast<uint32_t>(step)) {
    return Invalid("measurement.step = " + std::to_string(m.step()) + ", but the session's next step is " +
                   std::to_string(step));
  }
  if (!std::isfinite(m.timestamp())) return Invalid("measurement.timestamp must be a finite number (s)");
  *has_tip = false;
  if (m.tip().empty()) return grpc::Status::OK;
  std::string why;
  if (!CheckVector(m.tip(), 3, "measurement.tip", &why)) {
    return Invalid(why + " (the measured tip in metres, spatial; none: no measurement this step)");
  }
  *tip = Vec3(m.tip(0), m.tip(1), m.tip(2));
  *has_tip = true;
  return grpc::Status::OK;
}

}  // namespace

grpc::Status ServeTrack(const ServerOptions& options, const TrackCall& call,
                        grpc::ServerReaderWriterInterface<v1::TrackReply, v1::TrackRequest>* stream,
                        std::atomic<int>* sessions, v1::Status* result) {
  *result = v1::STATUS_UNSPECIFIED;
  v1::TrackRequest request;
  if (!stream->Read(&request)) {
    if (call.stopped()) return call.stopped_status("the track session (before its first message)");
    return Invalid("the stream ended before its first message (open: a TrackOpen)");
  }
  if (request.request_case() != v1::TrackRequest::kOpen) {
    return Invalid(request.request_case() == v1::TrackRequest::kMeasurement
                       ? "the first message must be open (a TrackOpen), not a measurement"
                       : "the first message must be open (a TrackOpen): request is not set");
  }
  Session session(sessions);
  grpc::Status s = ReadOpen(options, call, request.open(), &session);
  if (!s.ok()) return s;

  const auto t0 = Clock::now();
  bool cancelled = false;
  std::string why;
  Status status = Status::kOk;
  const PlanCallback stop_on_cancel = [&](const PlanProgress&) {
    if (call.stopped()) cancelled = true;
    return !cancelled;
  };
  bool started = session.controller.Start(*session.model, session.u0, session.via, session.options, &why, &status,
                                          stop_on_cancel);
  if (started && session.settle) started = StartSettle(&session, stop_on_cancel, &why, &status);
  if (cancelled || call.stopped()) return call.stopped_status("the track session's nominal plan");
  if (!started && status == Status::kInvalidRequest) return Invalid("open: " + why);

  v1::TrackReply reply;
  v1::TrackStarted* st = reply.mutable_started();
  if (started) {
    FillStarted(session, std::chrono::duration<double>(Clock::now() - t0).count(), st);
  } else {
    st->set_status(ToProto(status));
    st->set_message(why);
  }
  *result = st->status();
  if (reply.ByteSizeLong() > static_cast<size_t>(options.max_message_bytes)) {
    return {grpc::StatusCode::RESOURCE_EXHAUSTED, "the session's start would take more than this server's limit of " +
                                                      std::to_string(options.max_message_bytes) +
                                                      " bytes (--max-message-bytes): send fewer via points"};
  }
  if (!stream->Write(reply)) return call.stopped_status("sending the session's start");
  const int n = started ? session.total_steps() : 0;
  if (n <= 0) return grpc::Status::OK;  // nothing (more) to control

  TrackingController& controller = session.controller;
  const PlanResult& plan = controller.plan();
  const int settle_steps = session.settle_steps();
  int r = 0;  // the session's step: measurements taken so far
  auto where = [&]() { return " (after " + std::to_string(r) + " of " + std::to_string(n) + " steps)"; };
  while (true) {
    if (!stream->Read(&request)) {
      if (call.stopped()) return call.stopped_status("the track session" + where());
      return grpc::Status::OK;  // the client closed its session early
    }
    if (call.stopped()) return call.stopped_status("the track session" + where());
    if (request.request_case() == v1::TrackRequest::kOpen) {
      return Invalid("open: this stream's session is open already (one TrackOpen a stream)");
    }
    if (request.request_case() != v1::TrackRequest::kMeasurement) {
      return Invalid("request is not set: send measurement (a TrackMeasurement)");
    }
    const v1::TrackMeasurement& m = request.measurement();
    Vec3 tip;
    bool has_tip = false;
    if (!(s = ReadMeasurement(m, r, &tip, &has_tip)).ok()) return s;
    const v1::TrackPhase phase = session.PhaseOf(r);
    if (phase == v1::TRACK_PHASE_SETTLE_POSITIONING && !has_tip) {
      return Invalid("measurement.tip is required at step " + std::to_string(r) +
                     ": the settle's positioning steps on a fresh image of the tip (TRACK_PHASE_SETTLE_POSITIONING)");
    }
    reply.Clear();
    v1::TrackCommand* cmd = reply.mutable_command();
    cmd->set_timestamp(m.timestamp());
    cmd->set_step(static_cast<uint32_t>(r + 1));
    cmd->set_phase(phase);
    auto fail = [&](const std::string& message) {
      cmd->set_status(v1::STATUS_NOT_CONVERGED);
      cmd->set_message("step " + std::to_string(r + 1) + ": " + message);
      cmd->set_done(true);
      *result = cmd->status();
      if (!stream->Write(reply)) return call.stopped_status("sending the command of step " + std::to_string(r + 1));
      return grpc::Status::OK;
    };
    if (phase == v1::TRACK_PHASE_RUN) {
      ControlOutput out;
      if (!controller.Update(has_tip ? &tip : nullptr, &out, &why)) return fail(why);
      for (int i = 0; i < out.currents.size(); ++i) cmd->add_currents(out.currents[i]);
      SetPoint(out.desired, cmd->mutable_desired());
      SetPoint(out.estimate, cmd->mutable_estimate());
      SetPoint(out.bias, cmd->mutable_bias());
      cmd->set_via_index(static_cast<uint32_t>(std::max(0, out.via_index)));
      cmd->set_on_path(out.via_index >= 0);
      cmd->set_feedback(out.feedback);
      cmd->set_update_seconds(out.update_seconds);
      cmd->set_nominal_seconds(out.nominal_seconds);
    } else {
      // The settle: the approach's currents, or a positioning step towards via point 0.
      VectorXd u;
      if (phase == v1::TRACK_PHASE_SETTLE_APPROACH) {
        u = session.approach[r];
      } else {
        const auto tu = Clock::now();
        if (!controller.Settle(tip, &u, &why)) return fail("the settle: " + why);
        cmd->set_update_seconds(std::chrono::duration<double>(Clock::now() - tu).count());
      }
      for (int i = 0; i < u.size(); ++i) cmd->add_currents(u[i]);
      SetPoint(session.via[0], cmd->mutable_desired());
      if (r + 1 == settle_steps) {  // the settle's end is the path's start (RunTrack's record)
        const PlanStep& first = plan.steps[controller.first_step()];
        SetPoint(first.surface, cmd->mutable_desired());
        cmd->set_via_index(static_cast<uint32_t>(std::max(0, first.via_index)));
        cmd->set_on_path(first.via_index >= 0);
      }
    }
    ++r;
    cmd->set_status(v1::STATUS_OK);
    cmd->set_done(r == n);
    cmd->set_next_phase(r < n ? session.PhaseOf(r) : v1::TRACK_PHASE_UNSPECIFIED);
    *result = cmd->status();
    if (!stream->Write(reply)) return call.stopped_status("sending the command of step " + std::to_string(r));
    if (r == n) return grpc::Status::OK;
  }
}

}  // namespace cathplan::server
