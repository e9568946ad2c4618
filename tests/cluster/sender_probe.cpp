// A job of one receiver (rank 0) and senders that stream messages to it without pause, on the
// ranks' own transport settings (worker::init_mpi), for failover_test's kills of senders in the
// middle of their messages. Each sender writes its pid to DIR/sender_RANK.pid once its first
// message is through. The receiver takes whatever arrives from each sender until DIR/stop
// appears, then prints one JSON line: for each sender, the messages it took and the seconds
// since the last one came. Then it ends the job through MPI_Abort, as a master that lost ranks
// does.
//
// Usage: sender_probe DIR

#include <fmt/format.h>
#include <mpi.h>
#include <unistd.h>

#include <chrono>
#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <list>
#include <string>
#include <thread>
#include <vector>

#include "worker/transport.h"

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

// Large enough that each message goes as many fragments, as a partial frame does.
constexpr int kMessageBytes = 256 * 1024;
constexpr int kTag = 7;

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// A message taken from one sender: probed, then received without blocking. A receive that
// does not complete (its sender died in it) is left to MPI with its buffer.
struct Incoming {
  MPI_Request request = MPI_REQUEST_NULL;
  std::vector<std::byte> bytes;
  Clock::time_point started{};
};

[[noreturn]] void receive(const std::filesystem::path& dir, int senders) {
  std::vector<Incoming> incoming(static_cast<std::size_t>(senders) + 1);
  std::vector<long> taken(incoming.size(), 0);
  std::vector<Clock::time_point> last(incoming.size(), Clock::now());
  std::list<std::vector<std::byte>> abandoned;
  const Clock::time_point give_up = Clock::now() + 120s;
  while (!std::filesystem::exists(dir / "stop") && Clock::now() < give_up) {
    for (int rank = 1; rank <= senders; ++rank) {
      Incoming& in = incoming[static_cast<std::size_t>(rank)];
      if (in.request == MPI_REQUEST_NULL) {
        int found = 0;
        MPI_Message message = MPI_MESSAGE_NULL;
        if (MPI_Improbe(rank, kTag, MPI_COMM_WORLD, &found, &message, MPI_STATUS_IGNORE) !=
                MPI_SUCCESS ||
            !found) {
          continue;
        }
        in.bytes.resize(kMessageBytes);
        if (MPI_Imrecv(in.bytes.data(), kMessageBytes, MPI_BYTE, &message, &in.request) !=
            MPI_SUCCESS) {
          in.request = MPI_REQUEST_NULL;
          continue;
        }
        in.started = Clock::now();
      }
      int done = 0;
      if (MPI_Test(&in.request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS) {
        in.request = MPI_REQUEST_NULL;
      } else if (done) {
        ++taken[static_cast<std::size_t>(rank)];
        last[static_cast<std::size_t>(rank)] = Clock::now();
      } else if (Clock::now() - in.started > 1s) {
        in.request = MPI_REQUEST_NULL;
        abandoned.push_back(std::move(in.bytes));
      }
    }
    std::this_thread::sleep_for(100us);
  }
  std::string json = "{\"senders\": [";
  for (int rank = 1; rank <= senders; ++rank) {
    json += fmt::format("{}{{\"rank\": {}, \"taken\": {}, \"silent_s\": {:.3f}}}",
                        rank > 1 ? ", " : "", rank, taken[static_cast<std::size_t>(rank)],
                        seconds(Clock::now() - last[static_cast<std::size_t>(rank)]));
  }
  json += "]}\n";
  std::fwrite(json.data(), 1, json.size(), stdout);
  std::fflush(stdout);
  shardcast::worker::abort_job(0);
}

[[noreturn]] void send(const std::filesystem::path& dir, int rank) {
  std::vector<std::byte> bytes(kMessageBytes, std::byte{1});
  bool told = false;
  for (;;) {
    MPI_Request request = MPI_REQUEST_NULL;
    if (MPI_Isend(bytes.data(), kMessageBytes, MPI_BYTE, 0, kTag, MPI_COMM_WORLD, &request) !=
        MPI_SUCCESS) {
      std::_Exit(1);
    }
    for (int done = 0; !done;) {
      if (MPI_Test(&request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS) std::_Exit(1);
    }
    if (!told) {
      std::ofstream(dir / fmt::format("sender_{}.pid", rank)) << getpid() << "\n";
      told = true;
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (!shardcast::worker::init_mpi(argc, argv).ok() || argc != 2) {
    std::fprintf(stderr, "usage: sender_probe DIR, with MPI_THREAD_MULTIPLE\n");
    shardcast::worker::abort_job(2);
  }
  int rank = 0;
  int size = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  const std::filesystem::path dir = argv[1];
  if (rank == 0) receive(dir, size - 1);
  send(dir, rank);
}
