project('asph', ['c', 'fortran'],
  version: '0.1.0',
  meson_version: '>= 1.1.0',
  default_options: ['buildtype=release', 'b_ndebug=if-release', 'warning_level=1'],
)

py = import('python').find_installation(pure: false)
py_dep = py.dependency()
fc = meson.get_compiler('fortran')

# Debian 12: fftw3 has a .pc, fftw3_mpi has none; MPI's Fortran .pc lacks mpi_f08.mod's
# directory, so the wrapper compiler is asked (BUILD-NOTES.md).
fftw = dependency('fftw3')
fftw_mpi = fc.find_library('fftw3_mpi')
mpi = dependency('mpi', language: 'fortran', method: 'config-tool')
hdf5 = dependency('hdf5', language: 'fortran')

fortran_args = ['-I' + fftw.get_variable(pkgconfig: 'includedir'), '-fimplicit-none']
march = get_option('march')
if march != ''
  fortran_args += ['-march=' + march]
endif
if get_option('checks')
  fortran_args += ['-fcheck=all', '-ffpe-trap=invalid,zero,overflow', '-g']
endif
add_project_arguments(fortran_args, language: 'fortran')

subdir('src/fortran')

# --- the f2py extension asph._engine ------------------------------------------------
incdir_numpy = run_command(py, ['-c', 'import numpy; print(numpy.get_include())'], check: true).stdout().strip()
incdir_f2py = run_command(py, ['-c', 'import numpy.f2py; print(numpy.f2py.get_include())'], check: true).stdout().strip()
np_dep = declare_dependency(compile_args: ['-I' + incdir_numpy, '-I' + incdir_f2py])

engine_src = custom_target('_engine_f2py',
  input: api_source,
  output: ['_enginemodule.c', '_engine-f2pywrappers2.f90'],
  command: [py, '-m', 'numpy.f2py', '@INPUT@', '-m', '_engine', '--lower', '--build-dir', '@OUTDIR@'],
)

py.extension_module('_engine',
  [engine_src, incdir_f2py / 'fortranobject.c'],
  link_with: asph_core,
  dependencies: [py_dep, np_dep, mpi, fftw, fftw_mpi],
  install: true,
  subdir: 'asph',
)

# --- the standalone program ----------------------------------------------------------
executable('asphpm', asphpm_sources,
  link_with: [asph_io, asph_core],
  dependencies: [mpi, fftw, fftw_mpi, hdf5],
  install: true,
)

# --- the Python package -------------------------------------------------------------
install_subdir('src/python/asph', install_dir: py.get_install_dir(), exclude_directories: ['__pycache__'],
  exclude_files: ['_build_info.py.in'])
# Package data (asph.resources): the stored reference profiles (regenerated in tests/data, where
# the tests read them) and the scenes the benchmarks and the stability suite run (runs/), so
# that an installed wheel needs no source tree. tests/unit/test_package.py checks these lists
# against asph.resources.
install_data(
  'tests/data/pancake1d_reference_a0.5.npz',
  'tests/data/pancake1d_reference_a1.0.npz',
  'tests/data/pancake1d_reference_a1.5.npz',
  'tests/data/pancake1d_reference_a3.0.npz',
  'tests/data/pancake1d_family_omega_b0.0625.npz',
  install_dir: py.get_install_dir() / 'asph' / 'data',
  install_tag: 'python-runtime',
)
install_data(
  'runs/pancake1d.nml',
  'runs/pancake2d_tilted.nml',
  'runs/sedov2d.nml',
  'runs/hdm2d.nml',
  'runs/hdm2d_small.nml',
  install_dir: py.get_install_dir() / 'asph' / 'data' / 'scenes',
  install_tag: 'python-runtime',
)
vcs_tag(input: 'src/python/asph/_build_info.py.in', output: '_build_info.py',
  command: ['git', '-C', meson.project_source_root(), 'rev-parse', '--short=12', 'HEAD'],
  fallback: 'unknown', install: true, install_dir: py.get_install_dir() / 'asph')
