"""`asph bench`: the benchmarks (numbers about speed live here, never in tests).

* :mod:`.hydro`: the SPH/ASPH table of shock tubes (`asph bench`) and the 2D tilted pancake
  (`asph bench --pancake2d`);
* :mod:`.bins`: the global step against the time bins (`asph bench --bins`);
* :mod:`.hdm2d`: the paper-resolution 2D HDM universe (`asph bench --hdm2d`);
* :mod:`.pm`: one PM force computation against its bare FFTs (`asph bench --pm`).

The scenes they run are the package's copies of runs/ (asph.resources.scene_file).
"""
