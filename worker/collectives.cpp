#include "worker/collectives.h"

#include <algorithm>
#include <chrono>
#include <limits>
#include <string_view>
#include <thread>

#include <fmt/format.h>

namespace shardcast::worker {
namespace {

int as_count(std::size_t size) {
  if (size > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    // MPI counts are ints; no message of this protocol comes near 2 GiB (a frame's pixels
    // are 28 bytes each, a 16384^2 frame 7.5 GiB: such frames are refused by the camera cap).
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  return static_cast<int>(size);
}

std::string_view thread_level_name(int level) {
  switch (level) {
    case MPI_THREAD_SINGLE:
      return "MPI_THREAD_SINGLE";
    case MPI_THREAD_FUNNELED:
      return "MPI_THREAD_FUNNELED";
    case MPI_THREAD_SERIALIZED:
      return "MPI_THREAD_SERIALIZED";
    case MPI_THREAD_MULTIPLE:
      return "MPI_THREAD_MULTIPLE";
    default:
      return "an unknown level";
  }
}

}  // namespace

absl::Status init_mpi(int& argc, char**& argv) {
  int provided = MPI_THREAD_SINGLE;
  MPI_Init_thread(&argc, &argv, kThreadSupport, &provided);
  if (provided < kThreadSupport) {
    return absl::FailedPreconditionError(
        fmt::format("the MPI library provides {} where shardcast needs {}: MPI is called from "
                    "one thread beside others that never call it",
                    thread_level_name(provided), thread_level_name(kThreadSupport)));
  }
  return absl::OkStatus();
}

void wait_yielding(MPI_Request& request) {
  constexpr auto kFirstSleep = std::chrono::microseconds(10);
  constexpr auto kLongestSleep = std::chrono::microseconds(200);
  auto sleep = kFirstSleep;
  for (int done = 0;;) {
    MPI_Test(&request, &done, MPI_STATUS_IGNORE);
    if (done) return;
    std::this_thread::sleep_for(sleep);
    sleep = std::min(2 * sleep, kLongestSleep);
  }
}

std::vector<std::byte> broadcast_bytes(MPI_Comm comm, int root, std::vector<std::byte> bytes) {
  std::uint64_t size = bytes.size();
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Ibcast(&size, 1, MPI_UINT64_T, root, comm, &request);
  wait_yielding(request);
  bytes.resize(size);
  MPI_Ibcast(bytes.data(), as_count(size), MPI_BYTE, root, comm, &request);
  wait_yielding(request);
  return bytes;
}

std::vector<std::vector<std::byte>> gather_bytes(MPI_Comm comm, int root,
                                                 std::span<const std::byte> bytes) {
  int rank = 0;
  int size = 0;
  MPI_Comm_rank(comm, &rank);
  MPI_Comm_size(comm, &size);
  const int count = as_count(bytes.size());
  std::vector<int> counts(rank == root ? static_cast<std::size_t>(size) : 0);
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Igather(&count, 1, MPI_INT, counts.data(), 1, MPI_INT, root, comm, &request);
  wait_yielding(request);
  std::vector<int> offsets(counts.size());
  std::size_t total = 0;
  for (std::size_t r = 0; r < counts.size(); ++r) {
    offsets[r] = as_count(total);
    total += static_cast<std::size_t>(counts[r]);
  }
  std::vector<std::byte> all(total);
  MPI_Igatherv(bytes.data(), count, MPI_BYTE, all.data(), counts.data(), offsets.data(), MPI_BYTE,
               root, comm, &request);
  wait_yielding(request);
  std::vector<std::vector<std::byte>> out(counts.size());
  for (std::size_t r = 0; r < counts.size(); ++r) {
    const auto begin = all.begin() + offsets[r];
    out[r].assign(begin, begin + counts[r]);
  }
  return out;
}

std::vector<std::vector<std::byte>> all_to_all_bytes(
    MPI_Comm comm, const std::vector<std::vector<std::byte>>& outgoing) {
  const std::size_t ranks = outgoing.size();
  std::vector<int> send_counts(ranks), send_offsets(ranks), recv_counts(ranks),
      recv_offsets(ranks);
  std::vector<std::byte> send;
  for (std::size_t r = 0; r < ranks; ++r) {
    send_offsets[r] = as_count(send.size());
    send_counts[r] = as_count(outgoing[r].size());
    send.insert(send.end(), outgoing[r].begin(), outgoing[r].end());
  }
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Ialltoall(send_counts.data(), 1, MPI_INT, recv_counts.data(), 1, MPI_INT, comm, &request);
  wait_yielding(request);
  std::size_t total = 0;
  for (std::size_t r = 0; r < ranks; ++r) {
    recv_offsets[r] = as_count(total);
    total += static_cast<std::size_t>(recv_counts[r]);
  }
  std::vector<std::byte> receive(total);
  MPI_Ialltoallv(send.data(), send_counts.data(), send_offsets.data(), MPI_BYTE, receive.data(),
                 recv_counts.data(), recv_offsets.data(), MPI_BYTE, comm, &request);
  wait_yielding(request);
  std::vector<std::vector<std::byte>> incoming(ranks);
  for (std::size_t r = 0; r < ranks; ++r) {
    const auto begin = receive.begin() + recv_offsets[r];
    incoming[r].assign(begin, begin + recv_counts[r]);
  }
  return incoming;
}

}  // namespace shardcast::worker
