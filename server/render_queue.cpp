#include "server/render_queue.h"

namespace shardcast::server {

std::future<bool> RenderQueue::submit(Job job,
                                      std::shared_ptr<const std::atomic<bool>> cancelled) {
  Entry entry{std::move(job), std::move(cancelled), {}};
  std::future<bool> done = entry.done.get_future();
  {
    std::lock_guard lock(mutex_);
    if (stopped_) {
      entry.done.set_value(false);
      return done;
    }
    entries_.push_back(std::move(entry));
  }
  wake_.notify_one();
  return done;
}

void RenderQueue::run(Cluster& cluster) {
  for (;;) {
    Entry entry;
    {
      std::unique_lock lock(mutex_);
      // Woken once a second with nothing to do, the cluster tells its workers it is alive.
      while (!wake_.wait_for(lock, std::chrono::seconds(1),
                             [&] { return stopped_ || !entries_.empty(); })) {
        lock.unlock();
        cluster.idle();
        lock.lock();
      }
      if (stopped_) return;
      entry = std::move(entries_.front());
      entries_.pop_front();
    }
    if (entry.cancelled && entry.cancelled->load()) {
      entry.done.set_value(false);
      continue;
    }
    entry.job(cluster);
    entry.done.set_value(true);
  }
}

void RenderQueue::stop() {
  std::deque<Entry> dropped;
  {
    std::lock_guard lock(mutex_);
    stopped_ = true;
    dropped.swap(entries_);
  }
  wake_.notify_all();
  for (Entry& entry : dropped) entry.done.set_value(false);
}

std::size_t RenderQueue::queued() const {
  std::lock_guard lock(mutex_);
  return entries_.size();
}

}  // namespace shardcast::server
