"""The files: strict, atomic JSON (`json_file`), gains files (`gains_file`), scenario files
(`scenario_file`: a scenario and its robot, e.g. an identified plant) and run logs (`log_file`).
The library writes only where it is asked to (`dj.save_gains`, `dj.save_scenario`, `dj.save_log`)."""
