#include "clients/cpp/track_session.h"

namespace cathplan::client {

TrackSession::~TrackSession() {
  if (stream_ && !finished_) {
    context_->TryCancel();
    stream_->Finish();
  }
}

grpc::Status TrackSession::Fail() {
  // The server ended the stream: its status says why.
  done_ = true;
  if (!finished_) {
    stream_->WritesDone();
    final_ = stream_->Finish();
    finished_ = true;
  }
  if (final_.ok()) return {grpc::StatusCode::INTERNAL, "the Track stream ended without an answer"};
  return final_;
}

grpc::Status TrackSession::Open(Client& client, const v1::TrackOpen& open, v1::TrackStarted* started,
                                const CallOptions& options) {
  if (stream_) return {grpc::StatusCode::FAILED_PRECONDITION, "this TrackSession was opened already"};
  context_ = std::make_unique<grpc::ClientContext>();
  client.Configure(context_.get(), options);
  stream_ = client.stub().Track(context_.get());
  done_ = false;
  v1::TrackRequest request;
  *request.mutable_open() = open;
  v1::TrackReply reply;
  if (!stream_->Write(request) || !stream_->Read(&reply)) return Fail();
  if (!reply.has_started()) {
    Cancel();
    return {grpc::StatusCode::INTERNAL, "the Track stream answered open with a command"};
  }
  started->Swap(reply.mutable_started());
  next_phase_ = started->phase();
  if (started->status() != v1::STATUS_OK) {
    done_ = true;
    return Finish();
  }
  return grpc::Status::OK;
}

grpc::Status TrackSession::Step(const std::vector<double>& tip, v1::TrackCommand* command, double timestamp) {
  v1::TrackMeasurement m;
  for (double x : tip) m.add_tip(x);
  m.set_step(static_cast<uint32_t>(steps_));
  m.set_timestamp(timestamp);
  return Step(m, command);
}

grpc::Status TrackSession::Step(const v1::TrackMeasurement& measurement, v1::TrackCommand* command) {
  if (!stream_ || done_) return {grpc::StatusCode::FAILED_PRECONDITION, "the Track session is not open"};
  v1::TrackRequest request;
  *request.mutable_measurement() = measurement;
  v1::TrackReply reply;
  if (!stream_->Write(request) || !stream_->Read(&reply)) return Fail();
  if (!reply.has_command()) {
    Cancel();
    return {grpc::StatusCode::INTERNAL, "the Track stream answered a measurement without a command"};
  }
  command->Swap(reply.mutable_command());
  steps_ = static_cast<int>(command->step());  // the server's next step
  next_phase_ = command->next_phase();
  if (command->done()) done_ = true;
  return grpc::Status::OK;
}

grpc::Status TrackSession::Finish() {
  if (!stream_) return {grpc::StatusCode::FAILED_PRECONDITION, "the Track session was never opened"};
  if (!finished_) {
    stream_->WritesDone();
    v1::TrackReply rest;
    while (stream_->Read(&rest)) {
    }
    final_ = stream_->Finish();
    finished_ = true;
  }
  done_ = true;
  return final_;
}

void TrackSession::Cancel() {
  if (!stream_ || finished_) return;
  context_->TryCancel();
  final_ = stream_->Finish();
  finished_ = true;
  done_ = true;
}

}  // namespace cathplan::client
