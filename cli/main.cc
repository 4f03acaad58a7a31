// citymesh: the command-line client (submit, status, watch, fetch, run). See commands.h.
#include <csignal>

#include "cli/commands.h"

int main(int argc, char** argv) {
  std::signal(SIGPIPE, SIG_IGN);  // a closed connection is an error to report, not a death
  return citymesh::cli::CitymeshMain(argc, argv);
}
