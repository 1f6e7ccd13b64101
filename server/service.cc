#include "server/service.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <mutex>
#include <new>
#include <thread>
#include <vector>

#include "calibration/calibrate.h"
#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "kkt/solve.h"
#include "model/model_io.h"
#include "planner/plan_output.h"
#include "planner/planner.h"
#include "planner/replay.h"
#include "server/design_experiment.h"
#include "server/stabilize_service.h"
#include "server/track_service.h"
#include "solver/proto_conversions.h"

namespace cathplan::server {
namespace {

using Clock = std::chrono::steady_clock;

// A call that overran the server's own deadline is cancelled outright this long after it,
// should its handler not have noticed (a write blocked on a client that does not read).
constexpr auto kCancelAfter = std::chrono::seconds(1);

grpc::Status Invalid(const std::string& message) {
  return {grpc::StatusCode::INVALID_ARGUMENT, message};
}

// A string from a request, cut short for a message.
// The methods whose handlers go through Call::Run (CheckedByHandler).
constexpr const char* kMethods[] = {"Equilibrium", "Jacobian",  "Plan",   "PutModel",        "GetModel",
                                    "EquilibriumBatch", "Calibrate", "Replay", "DesignExperiment",
                                    "Stabilize"};

// "/cathplan.v1.CatheterPlanner/Equilibrium" of "Equilibrium".
std::string FullName(const char* method) {
  return "/" + std::string(v1::CatheterPlanner::service_full_name()) + "/" + method;
}

std::string Quoted(const std::string& s) {
  return "'" + (s.size() <= 64 ? s : s.substr(0, 64) + "...") + "'";
}

const char* CodeName(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::NOT_FOUND: return "NOT_FOUND";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    default: return "OTHER";
  }
}

std::string OverLimit(const std::string& field, size_t count, int limit, const char* flag) {
  return field + " has " + std::to_string(count) + " entries, more than this server's limit of " +
         std::to_string(limit) + " (" + flag + ")";
}

// A list of numbers that reads as zeros when empty; otherwise exactly `size` finite ones.
bool VectorOrZeros(const google::protobuf::RepeatedField<double>& values, int size,
                   const std::string& field, VectorXd* out, std::string* why) {
  if (values.empty()) {
    *out = VectorXd::Zero(size);
    return true;
  }
  if (!CheckVector(values, size, field, why)) return false;
  *out = ToVector(values);
  return true;
}

grpc::Status CheckSolver(v1::Solver solver) {
  if (v1::Solver_IsValid(solver)) return grpc::Status::OK;
  return Invalid("solver " + std::to_string(static_cast<int>(solver)) + " is not a known Solver value");
}

// The answer must fit in one message.
grpc::Status CheckAnswerSize(size_t bytes, int limit, const std::string& hint) {
  if (bytes <= static_cast<size_t>(limit)) return grpc::Status::OK;
  return {grpc::StatusCode::RESOURCE_EXHAUSTED,
          "the answer would take " + std::to_string(bytes) + " bytes, more than this server's limit of " +
              std::to_string(limit) + " (--max-message-bytes): " + hint};
}

// The options of an equilibrium request: the command line's, within the deadline.
EquilibriumOptions RequestOptions(v1::Solver solver, double seconds_left) {
  EquilibriumOptions options;
  options.solver = FromProto(solver);
  options.max_seconds = std::min(options.max_seconds, std::max(seconds_left, 1e-3));
  return options;
}

// The server never crashes on a request: whatever escapes a handler is a status.
template <typename F>
grpc::Status Guarded(F&& body) {
  try {
    return body();
  } catch (const std::bad_alloc&) {
    return {grpc::StatusCode::RESOURCE_EXHAUSTED, "out of memory"};
  } catch (const std::exception& e) {
    return {grpc::StatusCode::INTERNAL, std::string("internal error: ") + e.what()};
  }
}

}  // namespace

// Every request in flight, with its deadline: the client's, or the server's default when
// the client set none or a later one. Past it, the request's cancel flag is raised (the
// Ipopt fallback polls it) and, a little later, a call still running is cancelled.
class CatheterPlannerService::Watchdog {
 public:
  struct Entry {
    grpc::ServerContext* context = nullptr;
    Clock::time_point deadline;
    bool server_deadline = false;  // ours rather than the client's
    std::atomic<bool> expired{false};
    bool cancel_sent = false;      // under mu_
  };

  Watchdog() : thread_([this] { Run(); }) {}
  ~Watchdog() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    thread_.join();
  }

  void Add(Entry* e) {
    std::lock_guard<std::mutex> lock(mu_);
    entries_.push_back(e);
  }
  void Remove(Entry* e) {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = std::find(entries_.begin(), entries_.end(), e);
    if (it != entries_.end()) {
      *it = entries_.back();
      entries_.pop_back();
    }
  }
  int size() const {
    std::lock_guard<std::mutex> lock(mu_);
    return static_cast<int>(entries_.size());
  }

 private:
  void Run() {
    std::unique_lock<std::mutex> lock(mu_);
    while (!stop_) {
      cv_.wait_for(lock, std::chrono::milliseconds(10));
      const auto now = Clock::now();
      for (Entry* e : entries_) {
        if (now < e->deadline) continue;
        e->expired.store(true, std::memory_order_relaxed);
        if (e->server_deadline && !e->cancel_sent && now >= e->deadline + kCancelAfter) {
          e->context->TryCancel();  // the entry is removed before its handler returns
          e->cancel_sent = true;
        }
      }
    }
  }

  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::vector<Entry*> entries_;
  bool stop_ = false;
  std::thread thread_;
};

// One request: its deadline, its log line, and the checks every handler shares.
class CatheterPlannerService::Call {
 public:
  Call(CatheterPlannerService* service, grpc::ServerContext* context, const char* method,
       const google::protobuf::Message& request)
      : service_(service), context_(context), method_(method), t0_(Clock::now()),
        request_bytes_(request.ByteSizeLong()) {
    const auto ours = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(service->options_.default_deadline_seconds));
    const auto client = context->deadline();
    const auto sys_now = std::chrono::system_clock::now();
    entry_.context = context;
    if (client != std::chrono::system_clock::time_point::max() && client - sys_now < ours) {
      entry_.deadline = t0_ + std::chrono::duration_cast<Clock::duration>(client - sys_now);
    } else {
      entry_.deadline = t0_ + ours;
      entry_.server_deadline = true;
    }
    service_->watchdog_->Add(&entry_);
  }
  ~Call() {
    if (holds_slot_) service_->access_->Release(principal_);
    service_->watchdog_->Remove(&entry_);
  }
  Call(const Call&) = delete;
  Call& operator=(const Call&) = delete;

  const ServerOptions& options() const { return service_->options_; }
  /// The token of the call (null state without a token file, or for a public method).
  const AccessControl::Principal& principal() const { return principal_; }

  /// The handler's whole run: the access gate, the body (whatever escapes it a status),
  /// the log line. `result(status)`: the answer's numerical status for the log, or "". A
  /// refused call's body does not run (the interceptor logged the refusal).
  template <typename Body, typename Result>
  grpc::Status Run(Body&& body, Result&& result) {
    grpc::Status refused;
    if (!Admitted(&refused)) return refused;
    const grpc::Status status = Guarded(std::forward<Body>(body));
    return Finish(status, result(status));
  }
  template <typename Body>
  grpc::Status Run(Body&& body) {
    return Run(std::forward<Body>(body), [](const grpc::Status&) { return std::string(); });
  }
  const std::atomic<bool>* cancel_flag() const { return &entry_.expired; }
  double SecondsLeft() const {
    return std::chrono::duration<double>(entry_.deadline - Clock::now()).count();
  }
  bool Expired() const { return Clock::now() >= entry_.deadline; }
  /// The client went away, or the deadline passed: stop working on it.
  bool Stopped() const { return Expired() || context_->IsCancelled(); }
  grpc::Status StoppedStatus(const std::string& what) const {
    if (context_->IsCancelled() && !Expired()) {
      return {grpc::StatusCode::CANCELLED, "the client cancelled " + what};
    }
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.3f s", std::chrono::duration<double>(entry_.deadline - t0_).count());
    return {grpc::StatusCode::DEADLINE_EXCEEDED,
            "the deadline (" + std::string(buf) +
                (entry_.server_deadline ? ", this server's --deadline" : ", the client's") +
                ") passed during " + what};
  }

  /// The equilibrium an EquilibriumRequest or a JacobianRequest asks for (the two carry the
  /// same fields): its model, currents and result; a status for bad input or an overrun.
  template <typename Request>
  grpc::Status SolveRequested(const Request& request, std::shared_ptr<const Model>* model,
                              VectorXd* u, EquilibriumResult* result) const {
    grpc::Status s = ResolveModel(request.has_model(), request.model(), request.model_id(), model);
    if (!s.ok()) return s;
    if (!(s = CheckSolver(request.solver())).ok()) return s;
    std::string why;
    VectorXd start;
    if (!VectorOrZeros(request.currents(), (*model)->num_currents(), "currents", u, &why) ||
        !VectorOrZeros(request.start_theta(), (*model)->num_dofs(), "start_theta", &start, &why) ||
        !CheckEquilibriumInput(**model, *u, start, &why)) {
      return Invalid(why);
    }
    *result = SolveEquilibrium(**model, *u, start, RequestOptions(request.solver(), SecondsLeft()),
                               0.0, cancel_flag());
    if (result->status == Status::kInvalidRequest) return Invalid(result->message);
    if (Expired()) return StoppedStatus("the equilibrium");
    return grpc::Status::OK;
  }

  /// Resolves the model of a request: inline (validated now) or held (validated when put).
  grpc::Status ResolveModel(bool has_model, const v1::Model& inline_model,
                            const std::string& model_id, std::shared_ptr<const Model>* out) const {
    if (has_model && !model_id.empty()) return Invalid("give either model or model_id, not both");
    if (!has_model && model_id.empty()) return Invalid("model or model_id is required");
    if (!model_id.empty()) {
      std::shared_ptr<const StoredModel> stored = service_->models_->Find(model_id);
      if (!stored) {
        return {grpc::StatusCode::NOT_FOUND,
                "model_id " + Quoted(model_id) + " is not held by this server (PutModel it first)"};
      }
      *out = std::shared_ptr<const Model>(stored, &stored->model);
      return grpc::Status::OK;
    }
    auto model = std::make_shared<Model>();
    grpc::Status status = ValidateModel(inline_model, "model", model.get());
    if (!status.ok()) return status;
    *out = std::move(model);
    return grpc::Status::OK;
  }

  /// The limits first (cheap, and before any work sized by the model), then every rule.
  grpc::Status ValidateModel(const v1::Model& proto, const std::string& field, Model* model) const {
    const std::string over = ModelLimitError(options(), proto, field);
    if (!over.empty()) return Invalid(over);
    std::string why;
    if (!ModelFromProto(proto, model, &why)) return Invalid(field + "." + why);
    return grpc::Status::OK;
  }

  /// Logs the request's line and returns its status. `result`: the numerical status of the
  /// answer, when there is one.
  grpc::Status Finish(const grpc::Status& status, const std::string& result) const {
    if (options().log_requests) {
      const double ms = 1e3 * std::chrono::duration<double>(Clock::now() - t0_).count();
      std::string detail;
      if (principal_.state) detail = " token=" + principal_.name();
      if (!result.empty()) detail += " " + result;
      if (!status.ok()) detail += ": " + status.error_message();
      std::fprintf(stderr, "cathplan serve: %s %zu B %s %.3f ms%s\n", method_, request_bytes_,
                   CodeName(status.error_code()), ms, detail.c_str());
    }
    return status;
  }

 private:
  /// Whether this call is admitted (always, without a token file): the interceptor's
  /// decision when it made one (a method missing from CheckedByHandler()), else this
  /// handler's own, before any work, its slot of the token's requests in flight held until
  /// the handler returns.
  bool Admitted(grpc::Status* refused) {
    const std::shared_ptr<AccessControl>& access = service_->access_;
    if (!access) return true;
    AccessControl::Decision decision;
    if (!access->Find(context_, &decision)) {
      decision = access->AdmitCall(FullName(method_), context_->client_metadata());
      if (decision.status.ok()) {
        holds_slot_ = true;
      } else if (options().log_requests) {
        LogRefusal(FullName(method_), decision, context_->peer());
      }
    }
    if (!decision.status.ok()) {
      *refused = decision.status;
      return false;
    }
    principal_ = decision.principal;
    return true;
  }

  CatheterPlannerService* service_;
  grpc::ServerContext* context_;
  const char* method_;
  Clock::time_point t0_;
  size_t request_bytes_;
  Watchdog::Entry entry_;
  AccessControl::Principal principal_;
  bool holds_slot_ = false;  // admitted here rather than by the interceptor
};

CatheterPlannerService::CatheterPlannerService(const ServerOptions& options,
                                               std::shared_ptr<ModelStore> models,
                                               std::shared_ptr<AccessControl> access)
    : options_(options), models_(std::move(models)), access_(std::move(access)),
      watchdog_(std::make_unique<Watchdog>()) {}

CatheterPlannerService::~CatheterPlannerService() = default;

int CatheterPlannerService::in_flight() const { return watchdog_->size(); }

std::set<std::string> CatheterPlannerService::CheckedByHandler() {
  std::set<std::string> names;
  for (const char* m : kMethods) names.insert(FullName(m));
  return names;
}

grpc::Status CatheterPlannerService::Equilibrium(grpc::ServerContext* context,
                                                 const v1::EquilibriumRequest* request,
                                                 v1::Equilibrium* response) {
  Call call(this, context, "Equilibrium", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    VectorXd u;
    EquilibriumResult r;
    if (request->has_previous()) {
      // A step of a sequence from an earlier answer's contact state: friction acts.
      grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
      if (!s.ok()) return s;
      if (!(s = CheckSolver(request->solver())).ok()) return s;
      std::string why;
      EquilibriumResult previous;
      if (!VectorOrZeros(request->currents(), model->num_currents(), "currents", &u, &why) ||
          !ResultFromProto(*model, request->previous(), &previous, &why)) {
        return Invalid(why);
      }
      SequenceOptions options = SequenceOptionsFor(FromProto(request->solver()));
      options.equilibrium = RequestOptions(request->solver(), call.SecondsLeft());
      r = EquilibriumAfter(*model, u, previous, options);
      if (r.status == Status::kInvalidRequest) return Invalid(r.message);
      if (call.Expired()) return call.StoppedStatus("the equilibrium");
      ToProto(*model, r, response);
      return grpc::Status::OK;
    }
    const grpc::Status s = call.SolveRequested(*request, &model, &u, &r);
    if (!s.ok()) return s;  // a refused request has no model
    NoteFrictionless(*model, &r);
    ToProto(*model, r, response);
    return s;
  }, [&](const grpc::Status& status) { return status.ok() ? v1::Status_Name(response->status()) : std::string(); });
}

grpc::Status CatheterPlannerService::Jacobian(grpc::ServerContext* context,
                                              const v1::JacobianRequest* request,
                                              v1::Jacobians* response) {
  Call call(this, context, "Jacobian", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    VectorXd u;
    EquilibriumResult r;
    const grpc::Status s = call.SolveRequested(*request, &model, &u, &r);
    // As `cathplan jacobian`: the Jacobians at a successful equilibrium only.
    if (s.ok()) ToProto(*model, u, r, response);
    return s;
  }, [&](const grpc::Status& status) {
    return status.ok() ? v1::Status_Name(response->equilibrium().status()) : std::string();
  });
}

grpc::Status CatheterPlannerService::Plan(grpc::ServerContext* context, const v1::PlanRequest* request,
                                          grpc::ServerWriter<v1::PlanUpdate>* writer) {
  Call call(this, context, "Plan", *request);
  v1::Status result = v1::STATUS_UNSPECIFIED;
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
    if (!s.ok()) return s;
    if (!model->has_surface()) return Invalid("model has no surface to plan on");
    const auto& via_points = request->via_points();
    if (via_points.empty()) return Invalid("via_points must not be empty");
    if (via_points.size() > options_.max_via_points) {
      return Invalid(OverLimit("via_points", via_points.size(), options_.max_via_points, "--max-via-points"));
    }
    std::vector<Eigen::Vector2d> via;
    via.reserve(via_points.size());
    for (int i = 0; i < via_points.size(); ++i) {
      const v1::Point2& p = via_points[i];
      if (!std::isfinite(p.y1()) || !std::isfinite(p.y2())) {
        return Invalid("via_points[" + std::to_string(i) + "] must be finite (y1, y2 in metres)");
      }
      via.emplace_back(p.y1(), p.y2());
    }
    std::string why;
    VectorXd u0;
    if (!VectorOrZeros(request->start_currents(), model->num_currents(), "start_currents", &u0, &why)) {
      return Invalid(why);
    }
    // The proto's defaults (a field left out reads as the default), then the server's limits.
    PlanOptions options;
    if (!FromProto(*request, &options, &why)) return Invalid(why);
    if (request->max_steps() > static_cast<uint32_t>(options_.max_steps)) {
      return Invalid("max_steps = " + std::to_string(request->max_steps()) +
                     " is more than this server's limit of " + std::to_string(options_.max_steps) +
                     " (--max-steps)");
    }
    if (request->max_steps() == 0) options.max_steps = std::min(options.max_steps, options_.max_steps);
    if (!options.IsValid(&why)) return Invalid(why);

    const int every = std::max(1, options_.plan_progress_every);
    bool write_failed = false, stopped = false;
    const PlanResult plan = PlanPath(*model, u0, via, options, [&](const PlanProgress& p) {
      if (options_.plan_step_hook) options_.plan_step_hook(p.step);
      if (call.Stopped()) {
        stopped = true;
        return false;
      }
      if (p.step % every != 0) return true;
      v1::PlanUpdate update;
      v1::PlanProgress* progress = update.mutable_progress();
      progress->set_step(static_cast<uint32_t>(p.step));
      progress->set_via_index(static_cast<uint32_t>(p.via_index));
      progress->set_via_count(static_cast<uint32_t>(p.via_count));
      progress->mutable_surface()->set_y1(p.surface[0]);
      progress->mutable_surface()->set_y2(p.surface[1]);
      if (!writer->Write(update)) {
        write_failed = true;
        return false;
      }
      return true;
    });
    if (stopped || write_failed || call.Stopped()) {
      return call.StoppedStatus("the plan (after " + std::to_string(plan.steps.size()) + " steps)");
    }
    if (plan.status == Status::kInvalidRequest) return Invalid(plan.message);
    v1::PlanUpdate update;
    ToProto(plan, update.mutable_result());
    result = update.result().status();
    s = CheckAnswerSize(update.ByteSizeLong(), options_.max_message_bytes,
                        "the plan has " + std::to_string(plan.steps.size()) + " steps; ask for fewer (max_steps)");
    if (!s.ok()) return s;
    if (!writer->Write(update)) return call.StoppedStatus("sending the plan");
    return grpc::Status::OK;
  }, [&](const grpc::Status&) { return result != v1::STATUS_UNSPECIFIED ? v1::Status_Name(result) : std::string(); });
}

grpc::Status CatheterPlannerService::PutModel(grpc::ServerContext* context,
                                              const v1::PutModelRequest* request,
                                              v1::PutModelResponse* response) {
  Call call(this, context, "PutModel", *request);
  return call.Run([&]() -> grpc::Status {
    if (!request->has_model()) return Invalid("model is required");
    Model model;
    grpc::Status s = call.ValidateModel(request->model(), "model", &model);
    if (!s.ok()) return s;
    std::string id = ModelId(request->model());
    // A model held already costs nothing; a new one counts against the token's share.
    const bool counted = access_ && call.principal().state && !models_->Find(id);
    std::string why;
    if (counted && !access_->ReserveModel(call.principal(), &why)) return {grpc::StatusCode::RESOURCE_EXHAUSTED, why};
    const ModelStore::PutResult put = models_->Put(request->model(), std::move(model), &id);
    if (counted && put != ModelStore::PutResult::kAdded) access_->UndoReserveModel(call.principal());
    if (put == ModelStore::PutResult::kFull) {
      return {grpc::StatusCode::RESOURCE_EXHAUSTED,
              "this server holds its limit of " + std::to_string(options_.max_models) + " models (--max-models)"};
    }
    response->set_model_id(id);
    return grpc::Status::OK;
  });
}

grpc::Status CatheterPlannerService::GetModel(grpc::ServerContext* context,
                                              const v1::GetModelRequest* request, v1::Model* response) {
  Call call(this, context, "GetModel", *request);
  return call.Run([&]() -> grpc::Status {
    if (request->model_id().empty()) return Invalid("model_id is required");
    std::shared_ptr<const StoredModel> stored = models_->Find(request->model_id());
    if (!stored) {
      return {grpc::StatusCode::NOT_FOUND,
              "model_id " + Quoted(request->model_id()) + " is not held by this server"};
    }
    *response = stored->proto;
    return grpc::Status::OK;
  });
}

grpc::Status CatheterPlannerService::EquilibriumBatch(grpc::ServerContext* context,
                                                      const v1::EquilibriumBatchRequest* request,
                                                      v1::EquilibriumBatch* response) {
  Call call(this, context, "EquilibriumBatch", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
    if (!s.ok()) return s;
    if (!(s = CheckSolver(request->solver())).ok()) return s;
    const int count = request->currents_size();
    if (count > options_.max_batch) {
      return Invalid(OverLimit("currents", count, options_.max_batch, "--max-batch"));
    }
    // At least theta and tip of every answer, 8 bytes a number: refuse now what cannot be sent.
    s = CheckAnswerSize(static_cast<size_t>(count) * 8 * (model->num_dofs() + 3), options_.max_message_bytes,
                        "send fewer current vectors per batch");
    if (!s.ok()) return s;
    std::vector<VectorXd> us(count);
    std::string why;
    const int m = model->num_currents();
    for (int i = 0; i < count; ++i) {
      if (!VectorOrZeros(request->currents(i).values(), m, "currents[" + std::to_string(i) + "].values", &us[i], &why)) {
        return Invalid(why);
      }
    }
    const EquilibriumOptions options = RequestOptions(request->solver(), call.SecondsLeft());
    const bool newton = options.solver == SolverKind::kDefault || options.solver == SolverKind::kNewton;
    // One workspace for the whole batch: the hot path allocates nothing per solve.
    std::unique_ptr<NewtonWorkspace> ws = newton ? std::make_unique<NewtonWorkspace>(*model) : nullptr;
    VectorXd start = VectorXd::Zero(model->num_dofs());
    double lambda = 0.0;
    response->mutable_results()->Reserve(count);
    for (int i = 0; i < count; ++i) {
      if (call.Expired() || (i % 16 == 15 && call.Stopped())) {
        return call.StoppedStatus("the batch (after " + std::to_string(i) + " of " + std::to_string(count) + ")");
      }
      EquilibriumResult r;
      if (newton) r = SolveWithNewton(*model, us[i], start, lambda, options, *ws);
      // Anything Newton alone did not settle goes through the one dispatcher (its Ipopt
      // fallback included), exactly as a single Equilibrium request would.
      if (!newton || (!r.is_success() && options.solver == SolverKind::kDefault)) {
        r = SolveEquilibrium(*model, us[i], start, options, lambda, call.cancel_flag());
      }
      ToProto(*model, r, response->add_results());
      if (request->warm_start() && r.is_success()) {
        start = r.theta;
        lambda = r.contact_force;
      }
    }
    if (call.Expired()) return call.StoppedStatus("the batch");
    return CheckAnswerSize(response->ByteSizeLong(), options_.max_message_bytes,
                           "send fewer current vectors per batch");
  });
}

grpc::Status CatheterPlannerService::Calibrate(grpc::ServerContext* context,
                                               const v1::CalibrateRequest* request,
                                               v1::CalibrateResponse* response) {
  Call call(this, context, "Calibrate", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
    if (!s.ok()) return s;
    v1::Model proto = request->model();
    if (!request->has_model()) {
      const std::shared_ptr<const StoredModel> stored = models_->Find(request->model_id());
      if (!stored) return {grpc::StatusCode::NOT_FOUND, "model_id is no longer held"};
      proto = stored->proto;
    }
    const int count = request->observations_size();
    if (count == 0) return Invalid("observations must not be empty");
    if (count > options_.max_batch) {
      return Invalid(OverLimit("observations", count, options_.max_batch, "--max-batch"));
    }
    std::vector<TipObservation> obs(count);
    std::string why;
    for (int i = 0; i < count; ++i) {
      const v1::Observation& o = request->observations(i);
      const std::string field = "observations[" + std::to_string(i) + "]";
      VectorXd tip;
      if (!VectorOrZeros(o.currents(), model->num_currents(), field + ".currents", &obs[i].u, &why)) return Invalid(why);
      if (o.tip_size() != 3 || !CheckVector(o.tip(), 3, field + ".tip", &why)) {
        return Invalid(why.empty() ? field + ".tip must have 3 numbers (m)" : why);
      }
      obs[i].tip = Vec3(o.tip(0), o.tip(1), o.tip(2));
      if (!(o.sigma() >= 0.0) || !std::isfinite(o.sigma())) return Invalid(field + ".sigma must be >= 0 (m)");
      obs[i].sigma = o.sigma();
    }
    CalibrationOptions options;
    for (const std::string& g : request->fit()) options.groups.push_back(g);
    if (options.groups.empty()) options.groups = DefaultCalibrationGroups(*model);
    if (request->noise() != 0.0) options.noise = request->noise();
    if (!request->loss().empty()) options.loss = request->loss();
    options.equilibrium = RequestOptions(v1::SOLVER_UNSPECIFIED, call.SecondsLeft());
    const CalibrationResult r = cathplan::Calibrate(proto, *model, obs, options);
    if (r.status == Status::kInvalidRequest) return Invalid(r.message);
    if (call.Expired()) return call.StoppedStatus("the calibration");
    response->set_status(ToProto(r.status));
    response->set_message(r.message);
    if (r.status == Status::kOk) {
      *response->mutable_model() = r.fitted;
      ToProto(r, response->mutable_report());
    }
    return grpc::Status::OK;
  }, [&](const grpc::Status& status) { return status.ok() ? v1::Status_Name(response->status()) : std::string(); });
}

grpc::Status CatheterPlannerService::DesignExperiment(grpc::ServerContext* context,
                                                      const v1::DesignExperimentRequest* request,
                                                      v1::DesignExperimentResponse* response) {
  Call call(this, context, "DesignExperiment", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
    if (!s.ok()) return s;
    v1::Model proto = request->model();
    if (!request->has_model()) {
      const std::shared_ptr<const StoredModel> stored = models_->Find(request->model_id());
      if (!stored) return {grpc::StatusCode::NOT_FOUND, "model_id is no longer held"};
      proto = stored->proto;
    }
    DesignOptions options;
    std::string why;
    if (!DesignOptionsFromRequest(*request, *model, &options, &why)) return Invalid(why);
    options.equilibrium = RequestOptions(v1::SOLVER_UNSPECIFIED, call.SecondsLeft());
    const ExperimentDesign d = cathplan::DesignExperiment(proto, *model, options);
    if (d.status == Status::kInvalidRequest) return Invalid(d.message);
    if (call.Expired()) return call.StoppedStatus("the experiment design");
    ToProto(d, response);
    return grpc::Status::OK;
  }, [&](const grpc::Status& status) { return status.ok() ? v1::Status_Name(response->status()) : std::string(); });
}

grpc::Status CatheterPlannerService::Replay(grpc::ServerContext* context,
                                            const v1::ReplayRequest* request, v1::Plan* response) {
  Call call(this, context, "Replay", *request);
  return call.Run([&]() -> grpc::Status {
    std::shared_ptr<const Model> model;
    grpc::Status s = call.ResolveModel(request->has_model(), request->model(), request->model_id(), &model);
    if (!s.ok()) return s;
    if (!(s = CheckSolver(request->solver())).ok()) return s;
    if (request->plan().steps_size() > options_.max_steps) {
      return Invalid(OverLimit("plan.steps", request->plan().steps_size(), options_.max_steps, "--max-steps"));
    }
    std::vector<PlanStep> steps;
    std::string why;
    if (!PlanStepsFromProto(*model, request->plan(), &steps, &why)) return Invalid(why);
    SequenceOptions options = SequenceOptionsFor(FromProto(request->solver()));
    options.equilibrium = RequestOptions(request->solver(), call.SecondsLeft());
    const PlanResult replay = ReplayPlan(*model, steps, options, call.cancel_flag());
    if (call.Stopped()) return call.StoppedStatus("the replay (after " + std::to_string(replay.steps.size()) + " steps)");
    if (replay.status == Status::kInvalidRequest) return Invalid(replay.message);
    ToProto(replay, response);
    return CheckAnswerSize(response->ByteSizeLong(), options_.max_message_bytes,
                           "the replay has " + std::to_string(replay.steps.size()) + " steps; send fewer");
  }, [&](const grpc::Status& status) { return status.ok() ? v1::Status_Name(response->status()) : std::string(); });
}

grpc::Status CatheterPlannerService::Track(grpc::ServerContext* context,
                                           grpc::ServerReaderWriter<v1::TrackReply, v1::TrackRequest>* stream) {
  Call call(this, context, "Track", v1::TrackRequest());
  v1::Status result = v1::STATUS_UNSPECIFIED;
  return call.Run([&]() -> grpc::Status {
    TrackCall hooks;
    hooks.resolve_model = [&](bool has_model, const v1::Model& model, const std::string& id,
                              std::shared_ptr<const Model>* out) { return call.ResolveModel(has_model, model, id, out); };
    hooks.stopped = [&]() { return call.Stopped(); };
    hooks.stopped_status = [&](const std::string& what) { return call.StoppedStatus(what); };
    return ServeTrack(options_, hooks, stream, &track_sessions_, &result);
  }, [&](const grpc::Status&) { return result != v1::STATUS_UNSPECIFIED ? v1::Status_Name(result) : std::string(); });
}

grpc::Status CatheterPlannerService::Stabilize(grpc::ServerContext* context, const v1::StabilizeRequest* request,
                                               v1::StabilizeResponse* response) {
  Call call(this, context, "Stabilize", *request);
  return call.Run([&]() -> grpc::Status {
    StabilizeCall hooks;
    hooks.resolve_model = [&](bool has_model, const v1::Model& model, const std::string& id,
                              std::shared_ptr<const Model>* out) { return call.ResolveModel(has_model, model, id, out); };
    hooks.seconds_left = [&]() { return call.SecondsLeft(); };
    hooks.cancel = call.cancel_flag();
    hooks.stopped = [&]() { return call.Stopped(); };
    hooks.stopped_status = [&](const std::string& what) { return call.StoppedStatus(what); };
    return ServeStabilize(options_, hooks, *request, response);
  }, [&](const grpc::Status& status) { return status.ok() ? v1::Status_Name(response->status()) : std::string(); });
}

}  // namespace cathplan::server
