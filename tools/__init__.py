"""altguard's tools (demo flight, plots, the paper's results, benches), installed as `altguard_tools`."""
