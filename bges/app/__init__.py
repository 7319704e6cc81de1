"""The application shell: the command-line tools, training as a library call, trained
policies, plots and benchmarks."""
