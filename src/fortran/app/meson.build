# app: the standalone program. The executable itself is declared in the top-level meson.build
# so that it lands in the build directory's root (build/cp311/asphpm, where the tests look).

# The version (configure time) and git revision (build time, as the Python package's
# _build_info.py) of the standalone program: a generated module asph_build_info.
build_info_in = configure_file(input: 'asph_build_info.f90.in', output: 'asph_build_info.f90.vcs',
  configuration: {'VERSION': meson.project_version(), 'VCS_TAG': '@VCS_TAG@'})
build_info_f90 = vcs_tag(input: build_info_in, output: 'asph_build_info.f90',
  command: ['git', '-C', meson.project_source_root(), 'rev-parse', '--short=12', 'HEAD'],
  fallback: 'unknown')
asphpm_sources = [files('asphpm.f90'), build_info_f90]
