# Print what run_irace.py needs from an irace (3.5) log file, tab separated:
#   iteration <k> <experiments used up to k> <elite id> <its mean cost> <its command line>
#   final <elite id> <its mean cost> <its command line>     (irace's final elites, best first)
#   used <experiments used>
# The mean of an iteration's elite is over the instances it had run on by the end of iteration k:
# the "mean value" irace prints for its best-so-far configuration.
# Usage: Rscript read_log.R irace.Rdata
suppressPackageStartupMessages(library(irace))
load(commandArgs(trailingOnly = TRUE)[1])
r <- iraceResults
p <- r$parameters
log <- r$experimentLog
command <- function(id) {
  conf <- r$allConfigurations[r$allConfigurations$.ID. == id, p$names, drop = FALSE]
  buildCommandLine(conf[1, , drop = FALSE], p$switches)
}
mean_cost <- function(id, k) {
  done <- log[log[, "iteration"] <= k & log[, "configuration"] == id, "instance"]
  mean(r$experiments[done, as.character(id)])
}
out <- function(...) cat(paste(..., sep = "\t"), "\n", sep = "")
for (k in seq_along(r$iterationElites)) {
  id <- r$iterationElites[k]
  out("iteration", k, sum(log[, "iteration"] <= k), id, format(mean_cost(id, k), digits = 17), command(id))
}
last <- length(r$iterationElites)
# Not getFinalElites(): in irace 3.5 it returns the elites in the order of their IDs, not best first.
for (id in r$allElites[[last]]) out("final", id, format(mean_cost(id, last), digits = 17), command(id))
out("used", r$state$experimentsUsedSoFar)
