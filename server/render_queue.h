#pragma once
// The one thread that drives the cluster (MPI from one thread), and the queue of work the gRPC
// handlers hand it. A handler submits a job and waits for it; each call (a RenderFrame, an
// Interact or RenderPath stream) has at most one job queued at a time, so first-in first-out
// is round robin over the calls: frames of concurrent clients interleave and none starves.
//
//   RenderQueue queue;
//   std::thread signals([&] { ...; queue.stop(); });   // from any thread
//   queue.run(cluster);                                 // on the MPI thread, until stop()
//
//   auto done = queue.submit([&](Cluster& c) { ... });  // from a handler
//   done.wait();  // true: it ran; false: the queue stopped first

#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <memory>
#include <mutex>

#include "server/cluster.h"

namespace shardcast::server {

class RenderQueue {
 public:
  using Job = std::function<void(Cluster&)>;

  // The future is true once `job` has run, false if the queue stopped before it ran or
  // `cancelled` was set by then (the job is then skipped, never run late).
  std::future<bool> submit(Job job, std::shared_ptr<const std::atomic<bool>> cancelled = nullptr);

  // Runs jobs on the calling thread, in order, until stop(); with none queued, calls
  // cluster.idle() about once a second.
  void run(Cluster& cluster);
  // run() returns after the job it is running; the jobs still queued are dropped (their futures
  // false), and so is every later submit.
  void stop();

  std::size_t queued() const;

 private:
  struct Entry {
    Job job;
    std::shared_ptr<const std::atomic<bool>> cancelled;
    std::promise<bool> done;
  };

  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<Entry> entries_;
  bool stopped_ = false;
};

}  // namespace shardcast::server
