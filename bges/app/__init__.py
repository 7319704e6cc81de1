"""The application shell: the command-line tools, training as a library call, trained
policies and plots (the benchmarks ``bges-bench`` runs are in :mod:`workers.bench`)."""
