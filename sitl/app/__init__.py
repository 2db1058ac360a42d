"""The application built on the simulator: the swarmcov command line, runs, sweeps,
benchmarks, the paper figures and the fuzzer."""
