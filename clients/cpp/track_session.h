// The client side of the `Track` RPC (calibration.md § cathplan track; server/track_service.h):
// one closed-loop session over a bidirectional stream, one message each way per control step.
//
//   cathplan::client::TrackSession session;
//   cathplan::v1::TrackOpen open;                 // model(_id), path, controller options
//   open.mutable_plan()->set_model_id("paper-catheter");
//   open.set_trajectory("circle");
//   cathplan::v1::TrackStarted started;
//   grpc::Status s = session.Open(*client, open, &started);
//   while (s.ok() && started.status() == cathplan::v1::STATUS_OK && !session.done()) {
//     std::vector<double> tip = Localise();      // the measured tip (m), `delay` steps old
//     cathplan::v1::TrackCommand command;
//     s = session.Step(tip, &command);
//     SendToCoils(command.currents());
//   }
//   s = session.Finish();
//
// A settled session (TrackOpen.settle) begins with the settle's steps: next_phase() says
// what the next measurement must be (TRACK_PHASE_SETTLE_APPROACH: none needed;
// TRACK_PHASE_SETTLE_POSITIONING: the tip as it is now; TRACK_PHASE_RUN: the tip `delay`
// steps old, not older than the settle's end).
//
// A session's state lives on the server while the stream is open; Cancel() (or destroying
// the session before Finish) ends it there too. Not thread-safe: one thread drives a session.
#pragma once

#include <memory>
#include <vector>

#include "clients/cpp/client.h"

namespace cathplan::client {

class TrackSession {
 public:
  TrackSession() = default;
  ~TrackSession();  // cancels a session still open
  TrackSession(const TrackSession&) = delete;
  TrackSession& operator=(const TrackSession&) = delete;

  /// Opens the stream, sends `open`, reads the TrackStarted. A status that is not OK is the
  /// stream's final one (bad input: INVALID_ARGUMENT naming the field). OK with
  /// started->status() not OK: the nominal plan failed; the session is over (done()).
  grpc::Status Open(Client& client, const v1::TrackOpen& open, v1::TrackStarted* started,
                    const CallOptions& options = {});

  /// One control step: the tip measured (3 numbers, m; empty: no measurement this step).
  /// *command: the currents to send and what the controller believes. A status that is not
  /// OK is the stream's final one; command->done() marks the last step.
  grpc::Status Step(const std::vector<double>& tip, v1::TrackCommand* command, double timestamp = 0.0);
  /// The same with a measurement of one's own (its step checked by the server when set).
  grpc::Status Step(const v1::TrackMeasurement& measurement, v1::TrackCommand* command);

  /// Half-closes the stream and returns its final status (OK after the last step, or when
  /// ending a session early).
  grpc::Status Finish();
  /// Cancels the call: the server ends the session and frees its state.
  void Cancel();

  /// The session is over on the server (the last command, a failure, or not open).
  bool done() const { return done_; }
  /// The session's next step (the measurements it has taken).
  int steps_sent() const { return steps_; }
  /// What the next measurement is for (TrackStarted.phase, then each TrackCommand.next_phase).
  v1::TrackPhase next_phase() const { return next_phase_; }

 private:
  grpc::Status Fail();

  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::TrackRequest, v1::TrackReply>> stream_;
  bool done_ = true;
  bool finished_ = false;
  int steps_ = 0;
  v1::TrackPhase next_phase_ = v1::TRACK_PHASE_UNSPECIFIED;
  grpc::Status final_;
};

}  // namespace cathplan::client
