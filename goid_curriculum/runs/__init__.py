"""The run application: wiring, run directories, and what is read back from their bags.

`train` and `launch` wire a run's graph, `run_dir` and `run_data` name and read its directory and bags,
`evaluation`, `plots` and `video` draw from them. The CLI (`goid_curriculum.cli`) sits on top; the library
packages (`ros`, `bag`, `curriculum`, `common`) and the nodes sit below (docs/design.md §7).
"""
