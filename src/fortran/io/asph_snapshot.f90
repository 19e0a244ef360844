!> HDF5 snapshots and IC files for the standalone program asphpm (the f2py extension does
!> not link HDF5; the Python driver writes the same layout with h5py, asph/snapshot.py).
!>
!> The layout is docs/snapshot-format.md (SWIFT's, with GADGET's names beside): /Header,
!> /Units, /InternalCodeUnits, /Parameters, /Policy, /HydroScheme, /Cosmology,
!> /SubgridScheme, /Scene, /Code, /PartType0 (gas), /PartType1 (dark matter), with the
!> values of asph/snapshot.py's `layout` table and GAS_FIELDS.  Attribute types follow what
!> h5py writes for the Python writer's values (asph_h5), and tests/unit/test_snapshot.py
!> checks that the two writers agree.  A snapshot is written as `path.tmp` and renamed to `path`
!> only when complete.
!>
!> Library code: errors are returned in `ierr` with a message (asph_errors), never stop.
module asph_snapshot
  use, intrinsic :: iso_fortran_env, only: int64, real64
  use hdf5, only: hid_t, hsize_t, h5fcreate_f, h5fopen_f, h5fclose_f, H5F_ACC_TRUNC_F, H5F_ACC_RDONLY_F
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INPUT, ERR_IO, raise_error, last_error_message, last_error_facts, error_facts_t
  use asph_state, only: state_t
  use asph_scene, only: config_t, write_resolved_scene
  use asph_particles, only: gas_t, dm_t, allocate_gas, allocate_dm, gas_fields, dm_fields, field_spec_t, &
                            field_view_t, gas_view, dm_view, COMP_VEC, COMP_TEN, FIELD_REAL => KIND_REAL, &
                            FIELD_INT => KIND_INT
  use asph_physics, only: describe_physics
  use asph_cosmology, only: code_units_t, code_units
  use asph_timers, only: n_phases, phase_names
  use asph_nml_flatten, only: nml_entry_t, flatten_namelist, nml_is_true, KIND_STR, KIND_INT, KIND_REAL, &
                              KIND_BOOL
  use asph_h5
  implicit none
  private
  public :: read_ic, write_snapshot, resolved_scene_text, read_text_file, tmp_suffix

  character(len=*), parameter :: tmp_suffix = '.tmp'
  character(len=*), parameter :: cgs_key = 'Conversion factor to CGS (not including cosmological corrections)'
  character(len=12), parameter :: unit_exponent_keys(5) = [character(len=12) :: 'U_L exponent', &
    'U_M exponent', 'U_t exponent', 'U_I exponent', 'U_T exponent']
  character(len=24), parameter :: unit_keys(6) = [character(len=24) :: 'UnitLength_in_cm', 'UnitMass_in_g', &
    'UnitVelocity_in_cm_per_s', 'UnitTime_in_s', 'UnitCurrent_in_cgs', 'UnitTemp_in_cgs']
  !> SWIFT's unit names (/Units and /InternalCodeUnits hold exactly these five; swiftsimio
  !> refuses others): mass, length, time, current, temperature.
  character(len=29), parameter :: swift_unit_keys(5) = [character(len=29) :: 'Unit mass in cgs (U_M)', &
    'Unit length in cgs (U_L)', 'Unit time in cgs (U_t)', 'Unit current in cgs (U_I)', &
    'Unit temperature in cgs (U_T)']
  !> The mean molecular weight of the Temperatures dataset (asph/snapshot.py MEAN_MOLECULAR_WEIGHT).
  real(dp), parameter :: mean_molecular_weight = 1.0_dp
  integer, parameter :: n_types = 6

  !> One particle dataset: unit exponents of (length, mass, time, current, temperature),
  !> its scale-factor exponent in comoving runs, and its description: a row of asph_particles'
  !> field table, or one of the two datasets the writers derive.  The same table is
  !> GAS_FIELDS in asph/snapshot.py (tests/unit/test_fields.py compares them).
  type :: field_t
    integer :: dims(5) = 0
    real(dp) :: a_exp = 0.0_dp
    character(len=240) :: description = ''
  end type field_t

contains

  function field_info(name, gamma) result(f)
    character(len=*), intent(in) :: name
    real(dp), intent(in) :: gamma
    type(field_t) :: f
    integer :: k
    do k = 1, size(gas_fields)
      if (gas_fields(k)%dataset == name) then
        f = field_t(gas_fields(k)%dims, gas_fields(k)%a_exp + gas_fields(k)%a_exp_gamma*gamma, &
                    gas_fields(k)%description)
        return
      end if
    end do
    do k = 1, size(dm_fields)
      if (dm_fields(k)%dataset == name) then
        f = field_t(dm_fields(k)%dims, dm_fields(k)%a_exp + dm_fields(k)%a_exp_gamma*gamma, dm_fields(k)%description)
        return
      end if
    end do
    select case (name)          ! the derived datasets (no field of their own)
    case ('SmoothingLengths')
      f = field_t([1, 0, 0, 0, 0], 1.0_dp, 'SWIFT''s smoothing length: twice the kernel''s standard '// &
                  'deviation per axis, sqrt(2) SmoothingLength for asph''s Gaussian (any SWIFT kernel with this '// &
                  'h has the same width)')
    case ('Temperatures')
      f = field_t([0, 0, 0, 0, 1], 0.0_dp, 'Gas temperature T = mu (gamma - 1) u m_p/k_B, physical, with '// &
                  'mu = 1 (HydroScheme/Mean molecular weight); in a static box (gamma - 1) u')
    case default
      f = field_t([0, 0, 0, 0, 0], 0.0_dp, 'unknown')
    end select
  end function field_info

  !> SWIFT's attributes of one dataset; the CGS factor from the code units (1 in a static
  !> box), multiplied out as asph/snapshot.py's _cgs_factor does (same doubles).
  subroutine dataset_attributes(dset, name, comoving, gamma, units, err)
    integer(hid_t), intent(in) :: dset
    character(len=*), intent(in) :: name
    logical, intent(in) :: comoving
    real(dp), intent(in) :: gamma
    type(code_units_t), intent(in) :: units
    integer, intent(inout) :: err
    type(field_t) :: f
    integer :: k, j
    real(dp) :: base(5), factor
    f = field_info(name, gamma)
    if (comoving) then
      call attr_reals(dset, 'a-scale exponent', [f%a_exp], err)
    else
      call attr_reals(dset, 'a-scale exponent', [0.0_dp], err)
    end if
    call attr_reals(dset, 'h-scale exponent', [0.0_dp], err)
    base = [units%length_cm, units%mass_g, units%time_s, 1.0_dp, 1.0_dp]
    factor = 1.0_dp
    do k = 1, 5
      do j = 1, abs(f%dims(k))
        if (f%dims(k) > 0) then
          factor = factor*base(k)
        else
          factor = factor/base(k)
        end if
      end do
    end do
    call attr_reals(dset, cgs_key, [factor], err)
    do k = 1, 5
      call attr_reals(dset, trim(unit_exponent_keys(k)), [real(f%dims(k), dp)], err)
    end do
    call attr_int32s(dset, 'Value stored as physical', [0], err)
    call attr_int32s(dset, 'Property can be converted to comoving', [1], err)
    call attr_string(dset, 'Description', trim(f%description), err)
    call dset_close(dset, err)
  end subroutine dataset_attributes

  ! ---------------------------------------------------------------------------- writing
  !> Write the state as a snapshot at `path` (on one rank: the caller is rank 0), with the
  !> particles `gas` and `dm` (all of them, gathered from the slabs in the loaded order).
  !> `scene_text` is the resolved scene; its /Scene attributes are derived from it.
  !> `crash`: this is a crash dump after a state error (/Code CrashDump = 1 and the error's
  !> message and facts, as the Python driver writes them).
  subroutine write_snapshot(path, s, gas, dm, scene_text, version, git_revision, ierr, crash)
    character(len=*), intent(in) :: path, scene_text, version, git_revision
    type(state_t), intent(in) :: s
    type(gas_t), intent(inout), target :: gas      ! inout: read through the field table's views
    type(dm_t), intent(inout), target :: dm
    integer, intent(out) :: ierr
    logical, intent(in), optional :: crash
    type(nml_entry_t), allocatable :: entries(:)
    integer :: n_entries, err, e, status
    integer(hid_t) :: file
    character(len=:), allocatable :: tmp
    character(len=msg_len) :: text
    logical :: is_crash

    ierr = 0
    is_crash = .false.        ! not `present(crash) .and. crash`: .and. need not short-circuit
    if (present(crash)) is_crash = crash
    call flatten_namelist(scene_text, entries, n_entries, ierr)
    if (ierr /= 0) return
    tmp = trim(path)//tmp_suffix
    err = 0
    h5_failed = ''
    call h5_init(err)
    if (err /= 0) then
      call raise_error(ERR_IO, 'cannot initialise the HDF5 library', ierr)
      return
    end if
    call h5fcreate_f(tmp, H5F_ACC_TRUNC_F, file, e)
    if (e /= 0) then
      call raise_error(ERR_IO, 'cannot create snapshot '''//tmp//''' (does the directory exist?)', ierr)
      return
    end if
    call write_header(file, s, gas%n, dm%n, err)
    call write_units_parameters(file, s, gas%n, err)
    call write_cosmology(file, s, err)
    call write_scene(file, scene_text, entries(1:n_entries), err)
    call write_code(file, s, version, git_revision, err, is_crash, gas, dm)
    if (gas%n > 0) call write_gas(file, s, gas, err)
    call kill_hook(path)
    if (dm%n > 0) call write_dm(file, s, dm, err)
    call h5fclose_f(file, e)
    if (err == 0 .and. e /= 0) then
      err = e
      h5_failed = 'closing the file'
    end if
    if (err /= 0) then
      call delete_file(tmp)
      write(text, '(a)') 'cannot write snapshot '''//trim(path)//''': HDF5 error at '//trim(h5_failed)
      call raise_error(ERR_IO, trim(text), ierr)
      return
    end if
    call rename(tmp, trim(path), status)
    if (status /= 0) then
      call delete_file(tmp)
      write(text, '(a,i0,a)') 'cannot rename '''//tmp//''' to '''//trim(path)//''' (error ', status, ')'
      call raise_error(ERR_IO, trim(text), ierr)
    end if
  end subroutine write_snapshot

  !> The test hook of tests/test_restart.py: ASPH_TEST_KILL_IN_SNAPSHOT = K kills the process
  !> with SIGKILL in the middle of its K-th snapshot write (checkpoints, `*.new`, not
  !> counted), to show that a kill leaves no half-written snapshot under its name.
  subroutine kill_hook(path)
    character(len=*), intent(in) :: path
    integer, save :: writes = 0
    character(len=32) :: value
    integer :: length, status, k, ios
    if (len_trim(path) >= 4) then
      if (path(len_trim(path) - 3:len_trim(path)) == '.new') return
    end if
    writes = writes + 1
    call get_environment_variable('ASPH_TEST_KILL_IN_SNAPSHOT', value, length, status)
    if (status /= 0 .or. length == 0) return
    read(value, *, iostat=ios) k
    if (ios == 0 .and. k == writes) call kill(getpid(), 9)
  end subroutine kill_hook

  !> EdS cosmic time t = (2/3) a^(3/2) in units of 1/H0 (PHYSICS.md §1.6), SWIFT's
  !> Header/Time; asph/snapshot.py's cosmic_time does the same operations.
  pure real(dp) function cosmic_time(a)
    real(dp), intent(in) :: a
    cosmic_time = (2.0_dp/3.0_dp)*a*sqrt(a)
  end function cosmic_time

  !> The state's scale factor: the time with expansion, 1 in a static box.
  pure real(dp) function scale_factor(s)
    type(state_t), intent(in) :: s
    scale_factor = 1.0_dp
    if (s%cfg%phys%expanding) scale_factor = s%t
  end function scale_factor

  !> /Header: GADGET's attributes (scalars) and SWIFT's (one-element arrays: swiftsimio and
  !> pynbody read them with [0]); the table is asph/snapshot.py's `layout`.
  subroutine write_header(file, s, ngas, ndm, err)
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    integer, intent(in) :: ngas, ndm
    integer, intent(inout) :: err
    integer(hid_t) :: g
    real(dp) :: box(3)
    integer(int64) :: counts(n_types)
    integer :: ndim
    real(dp) :: redshift, omega0, hubble_h, time
    logical :: eds
    eds = s%cfg%phys%expanding
    redshift = 0.0_dp
    omega0 = 0.0_dp
    hubble_h = 1.0_dp
    time = s%t
    if (eds) then   ! SWIFT: Time is the cosmic time, Scale-factor the scale factor
      redshift = 1.0_dp/s%t - 1.0_dp
      omega0 = 1.0_dp
      hubble_h = s%cfg%cosmo%hubble_h
      time = cosmic_time(s%t)
    end if
    ndim = s%cfg%ndim
    box = 1.0_dp                       ! unused dimensions: unit extent
    box(1:ndim) = s%cfg%box%size(1:ndim)
    counts = 0
    counts(1) = ngas
    counts(2) = ndm
    call h5_group(file, 'Header', g, err)
    call attr_reals(g, 'BoxSize', box, err)
    call attr_reals(g, 'Time', [time], err)
    call attr_reals(g, 'Scale-factor', [scale_factor(s)], err)
    call attr_reals(g, 'Redshift', [redshift], err)
    call attr_uint32s(g, 'NumPart_ThisFile', counts, err)
    call attr_uint32s(g, 'NumPart_Total', modulo(counts, 2_int64**32), err)
    call attr_uint32s(g, 'NumPart_Total_HighWord', counts/2_int64**32, err)
    call attr_reals(g, 'MassTable', spread(0.0_dp, 1, n_types), err)
    call attr_int32s(g, 'NumFilesPerSnapshot', [1], err)
    call attr_int32s(g, 'Dimension', [ndim], err)
    call attr_int32(g, 'Flag_Entropy_ICs', 0, err)
    call attr_int32(g, 'Flag_Cooling', 0, err)
    call attr_int32(g, 'Flag_Sfr', 0, err)
    call attr_int32(g, 'Flag_Feedback', 0, err)
    call attr_int32(g, 'Flag_DoublePrecision', 1, err)
    call attr_real(g, 'Omega0', omega0, err)
    call attr_real(g, 'OmegaLambda', 0.0_dp, err)
    call attr_real(g, 'HubbleParam', hubble_h, err)
    call attr_int32(g, 'Periodic', merge(1, 0, s%cfg%box%periodic), err)
    call attr_int64(g, 'StepCount', s%step, err)      ! steps taken to reach Time
    call h5_close_group(g, err)
  end subroutine write_header

  !> The code units of the run: 1 in a static box; with expansion those of PHYSICS.md §1.6
  !> for the scene's &cosmology (asph_cosmology's code_units).
  type(code_units_t) function run_units(s) result(u)
    type(state_t), intent(in) :: s
    if (s%cfg%phys%expanding) u = code_units(s%cfg%cosmo)
  end function run_units

  !> /Units and /InternalCodeUnits (SWIFT's five names), /Parameters (GADGET-4's keys and
  !> the SWIFT parameters yt reads), /Policy, /HydroScheme, /SubgridScheme (empty).
  subroutine write_units_parameters(file, s, ngas, err)
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    integer, intent(in) :: ngas
    integer, intent(inout) :: err
    integer(hid_t) :: g
    integer :: k, j
    type(code_units_t) :: u
    real(dp) :: values(6), swift_values(5)
    logical :: eds
    character(len=17), parameter :: unit_groups(2) = [character(len=17) :: 'Units', 'InternalCodeUnits']
    eds = s%cfg%phys%expanding
    u = run_units(s)
    values = [u%length_cm, u%mass_g, u%velocity_cm_s, u%time_s, 1.0_dp, 1.0_dp]
    swift_values = [u%mass_g, u%length_cm, u%time_s, 1.0_dp, 1.0_dp]
    do j = 1, size(unit_groups)
      call h5_group(file, trim(unit_groups(j)), g, err)
      do k = 1, size(swift_unit_keys)
        call attr_reals(g, trim(swift_unit_keys(k)), [swift_values(k)], err)
      end do
      call h5_close_group(g, err)
    end do
    call h5_group(file, 'Parameters', g, err)
    call attr_int32(g, 'ComovingIntegrationOn', merge(1, 0, eds), err)
    if (eds) then
      call attr_real(g, 'Omega0', 1.0_dp, err)
      call attr_real(g, 'OmegaLambda', 0.0_dp, err)
      call attr_real(g, 'OmegaBaryon', s%cfg%cosmo%omega_b, err)
      call attr_real(g, 'HubbleParam', s%cfg%cosmo%hubble_h, err)
      call attr_real(g, 'Hubble', 1.0_dp, err)
    else
      call attr_real(g, 'Omega0', 0.0_dp, err)
      call attr_real(g, 'OmegaLambda', 0.0_dp, err)
      call attr_real(g, 'OmegaBaryon', 0.0_dp, err)
      call attr_real(g, 'HubbleParam', 1.0_dp, err)
      call attr_real(g, 'Hubble', 0.0_dp, err)
    end if
    do k = 1, 3
      call attr_real(g, trim(unit_keys(k)), values(k), err)
    end do
    call attr_int32(g, 'InitialConditions:periodic', merge(1, 0, s%cfg%box%periodic), err)
    if (eds) then
      call attr_real(g, 'Cosmology:Omega_m', 1.0_dp, err)
      call attr_real(g, 'Cosmology:Omega_lambda', 0.0_dp, err)
      call attr_real(g, 'Cosmology:Omega_b', s%cfg%cosmo%omega_b, err)
      call attr_real(g, 'Cosmology:Omega_cdm', 1.0_dp - s%cfg%cosmo%omega_b, err)
      call attr_real(g, 'Cosmology:h', s%cfg%cosmo%hubble_h, err)
    end if
    call h5_close_group(g, err)
    call h5_group(file, 'Policy', g, err)
    call attr_int32s(g, 'cosmological integration', [merge(1, 0, eds)], err)
    call attr_int32s(g, 'hydrodynamics', [merge(1, 0, ngas > 0)], err)
    call h5_close_group(g, err)
    call h5_group(file, 'HydroScheme', g, err)
    call attr_reals(g, 'Adiabatic index', [s%cfg%hydro%gamma], err)
    call attr_int32s(g, 'Dimension', [s%cfg%ndim], err)
    call attr_string(g, 'Kernel function', 'Gaussian exp(-r^2/h^2) truncated at 3h', err)
    call attr_reals(g, 'Mean molecular weight', [mean_molecular_weight], err)
    call h5_close_group(g, err)
    call h5_group(file, 'SubgridScheme', g, err)
    call h5_close_group(g, err)
  end subroutine write_units_parameters

  !> /Cosmology: SWIFT's keys (one-element arrays; pynbody reads `Cosmological run` even
  !> in a static box), and ours: Omega_dm, the box in Mpc, the temperature unit.
  !> asph/units.py gives the Python writer the same values.
  subroutine write_cosmology(file, s, err)
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    integer, intent(inout) :: err
    integer(hid_t) :: g
    type(code_units_t) :: u
    u = run_units(s)
    call h5_group(file, 'Cosmology', g, err)
    if (.not. s%cfg%phys%expanding) then
      call attr_int32s(g, 'Cosmological run', [0], err)
      call h5_close_group(g, err)
      return
    end if
    call attr_int32s(g, 'Cosmological run', [1], err)
    call attr_reals(g, 'Omega_m', [1.0_dp], err)
    call attr_reals(g, 'Omega_lambda', [0.0_dp], err)
    call attr_reals(g, 'Omega_b', [s%cfg%cosmo%omega_b], err)
    call attr_reals(g, 'Omega_cdm', [1.0_dp - s%cfg%cosmo%omega_b], err)
    call attr_reals(g, 'Omega_r', [0.0_dp], err)
    call attr_reals(g, 'Omega_nu_0', [0.0_dp], err)
    call attr_reals(g, 'w_0', [-1.0_dp], err)
    call attr_reals(g, 'w_a', [0.0_dp], err)
    call attr_reals(g, 'h', [s%cfg%cosmo%hubble_h], err)
    call attr_reals(g, 'H0 [internal units]', [1.0_dp], err)
    call attr_reals(g, 'Scale-factor', [s%t], err)
    call attr_reals(g, 'Redshift', [1.0_dp/s%t - 1.0_dp], err)
    call attr_reals(g, 'Time [internal units]', [cosmic_time(s%t)], err)
    call attr_reals(g, 'Omega_dm', [s%cfg%cosmo%omega_dm], err)
    call attr_reals(g, 'Box size [Mpc]', [s%cfg%cosmo%box_mpc], err)
    call attr_reals(g, 'Temperature unit [K]', [u%temp_unit_k], err)
    call h5_close_group(g, err)
  end subroutine write_cosmology

  subroutine write_scene(file, scene_text, entries, err)
    integer(hid_t), intent(in) :: file
    character(len=*), intent(in) :: scene_text
    type(nml_entry_t), intent(in) :: entries(:)
    integer, intent(inout) :: err
    integer(hid_t) :: g
    integer :: k, j, width, ios
    integer(int64), allocatable :: ints(:)
    real(dp), allocatable :: reals(:)
    logical, allocatable :: bools(:)
    call h5_group(file, 'Scene', g, err)
    call attr_string(g, 'namelist', scene_text, err)
    do k = 1, size(entries)
      associate (en => entries(k), n => entries(k)%n)
        select case (en%kind)
        case (KIND_STR)
          width = 1
          do j = 1, n
            width = max(width, len(en%values(j)%text))
          end do
          call put_strings(en, width)
        case (KIND_INT)
          ints = [(0_int64, j = 1, n)]
          do j = 1, n
            read(en%values(j)%text, *, iostat=ios) ints(j)
            if (ios /= 0 .and. err == 0) then
              err = ios
              h5_failed = 'converting '//en%key
            end if
          end do
          if (n == 1) then
            call attr_int64(g, en%key, ints(1), err)
          else
            call attr_int64s(g, en%key, ints, err)
          end if
        case (KIND_REAL)
          reals = [(0.0_dp, j = 1, n)]
          do j = 1, n
            read(en%values(j)%text, *, iostat=ios) reals(j)
            if (ios /= 0 .and. err == 0) then
              err = ios
              h5_failed = 'converting '//en%key
            end if
          end do
          if (n == 1) then
            call attr_real(g, en%key, reals(1), err)
          else
            call attr_reals(g, en%key, reals, err)
          end if
        case (KIND_BOOL)
          bools = [(nml_is_true(en%values(j)%text), j = 1, n)]
          if (n == 1) then
            call attr_bool(g, en%key, bools(1), err)
          else
            call attr_bools(g, en%key, bools, err)
          end if
        end select
      end associate
    end do
    call h5_close_group(g, err)

  contains

    subroutine put_strings(en, width)
      type(nml_entry_t), intent(in) :: en
      integer, intent(in) :: width
      character(len=width) :: strings(en%n)
      integer :: i
      do i = 1, en%n
        strings(i) = en%values(i)%text
      end do
      if (en%n == 1) then
        call attr_string(g, en%key, strings(1), err)
      else
        call attr_strings(g, en%key, strings, err)
      end if
    end subroutine put_strings
  end subroutine write_scene

  subroutine write_code(file, s, version, git_revision, err, crash, gas, dm)
    use asph_timebins, only: bin_histogram
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: version, git_revision
    integer, intent(inout) :: err
    logical, intent(in) :: crash
    type(gas_t), intent(inout) :: gas
    type(dm_t), intent(inout) :: dm
    integer(hid_t) :: g
    integer :: k
    type(error_facts_t) :: f
    call h5_group(file, 'Code', g, err)
    call attr_string(g, 'Version', trim(version), err)
    call attr_string(g, 'GitRevision', trim(git_revision), err)
    call attr_string(g, 'ActivePhysics', trim(describe_physics(s%cfg%phys)), err)
    call attr_string(g, 'Driver', 'asphpm', err)
    do k = 1, n_phases
      call attr_real(g, 'Timer_'//trim(phase_names(k)), s%timers%seconds(k), err)
    end do
    call attr_int64(g, 'NeighbourListBuilds', int(s%pairs%builds, int64), err)
    call attr_int64(g, 'NeighbourListReuses', int(s%pairs%total_reuses, int64), err)
    call write_warnings(g, err)
    if (crash) then
      f = last_error_facts()
      call attr_int32(g, 'CrashDump', 1, err)
      call attr_string(g, 'CrashMessage', trim(last_error_message()), err)
      call attr_int64(g, 'CrashStep', f%step, err)
      call attr_int64(g, 'CrashParticle', f%particle, err)
      call attr_real(g, 'CrashDt', f%dt, err)
      if (len_trim(f%criterion) == 0) f%criterion = 'none'
      if (len_trim(f%quantity) == 0) f%quantity = 'none'
      call attr_string(g, 'CrashCriterion', trim(f%criterion), err)
      call attr_string(g, 'CrashQuantity', trim(f%quantity), err)
    end if
    ! time bins: particles per bin 0..max_bins (the occupied bins of this snapshot)
    if (allocated(gas%tbin) .and. gas%n > 0) &
      call attr_int64s(g, 'TimeBinHistogramGas', int(bin_histogram(s%cfg%time%max_bins, gas%tbin(1:gas%n)), int64), err)
    if (allocated(dm%tbin) .and. dm%n > 0) &
      call attr_int64s(g, 'TimeBinHistogramDM', int(bin_histogram(s%cfg%time%max_bins, dm%tbin(1:dm%n)), int64), err)
    call h5_close_group(g, err)
  end subroutine write_code

  !> /Code WarningCount (every occurrence so far) and Warnings (one line per kind, or
  !> 'none'): the run's non-fatal anomalies (asph_warnings).
  subroutine write_warnings(g, err)
    use asph_warnings, only: warning_total, warning_kinds, warning_summary
    integer(hid_t), intent(in) :: g
    integer, intent(inout) :: err
    character(len=msg_len), allocatable :: lines(:)
    integer :: k
    call attr_int64(g, 'WarningCount', int(warning_total(), int64), err)
    if (warning_kinds() == 0) then
      call attr_string(g, 'Warnings', 'none', err)
      return
    end if
    allocate(lines(warning_kinds()))
    do k = 1, size(lines)
      lines(k) = warning_summary(k)
    end do
    call attr_strings(g, 'Warnings', lines, err)
  end subroutine write_warnings

  !> /PartType0: every allocated gas field with a dataset (asph_particles' table), and the
  !> two datasets derived from them.
  subroutine write_gas(file, s, gas, err)
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    type(gas_t), intent(inout), target :: gas
    integer, intent(inout) :: err
    integer(hid_t) :: g, d
    real(dp) :: gamma, a, t_unit
    logical :: comoving
    integer :: ndim, k
    type(code_units_t) :: units
    type(field_view_t) :: views(size(gas_fields))
    ndim = s%cfg%ndim
    gamma = s%cfg%hydro%gamma
    comoving = s%cfg%phys%expanding
    units = run_units(s)
    do k = 1, size(gas_fields)
      views(k) = gas_view(gas, k)
    end do
    call h5_group(file, 'PartType0', g, err)
    call write_fields(g, ndim, gas%n, gas_fields, views, comoving, gamma, units, err)
    ! SWIFT's h is twice the kernel's standard deviation per axis: sqrt(2) h for exp(-r^2/h^2)
    call dset_reals(g, 'SmoothingLengths', gas%h*sqrt(2.0_dp), d, err)
    call dataset_attributes(d, 'SmoothingLengths', comoving, gamma, units, err)
    a = scale_factor(s)
    t_unit = 1.0_dp
    if (comoving) t_unit = units%temp_unit_k
    call dset_reals(g, 'Temperatures', mean_molecular_weight*(gamma - 1.0_dp)*gas%u*t_unit/(a*a), d, err)
    call dataset_attributes(d, 'Temperatures', comoving, gamma, units, err)
    call h5_close_group(g, err)
  end subroutine write_gas

  !> The datasets of the allocated fields of one particle type (views(k): row k of table,
  !> n particles): vectors with 3 columns (zeros beyond ndim, as readers expect), the ASPH
  !> metric M as the length tensor H = M^(-1/2), each with its unit attributes and alias.
  subroutine write_fields(g, ndim, n, table, views, comoving, gamma, units, err)
    integer(hid_t), intent(in) :: g
    integer, intent(in) :: ndim, n
    type(field_spec_t), intent(in) :: table(:)
    type(field_view_t), intent(in) :: views(:)
    logical, intent(in) :: comoving
    real(dp), intent(in) :: gamma
    type(code_units_t), intent(in) :: units
    integer, intent(inout) :: err
    integer(hid_t) :: d
    real(dp), allocatable :: pad(:, :)
    integer :: k
    do k = 1, size(table)
      associate (f => table(k), v => views(k))
        if (len_trim(f%dataset) == 0) cycle
        if (.not. (associated(v%r) .or. associated(v%i) .or. associated(v%l))) cycle
        if (f%kind == FIELD_REAL .and. f%comps == COMP_VEC) then
          allocate(pad(3, n))
          pad = 0.0_dp
          pad(1:ndim, :) = v%r(1:ndim, 1:n)
          call dset_reals2(g, trim(f%dataset), pad, d, err)
          deallocate(pad)
        else if (f%kind == FIELD_REAL .and. f%comps == COMP_TEN) then
          if (f%name == 'metric') then
            call dset_reals3(g, trim(f%dataset), length_tensors(ndim, reshape(v%r(:, 1:n), [ndim, ndim, n])), d, err)
          else
            call dset_reals3(g, trim(f%dataset), reshape(v%r(:, 1:n), [ndim, ndim, n]), d, err)
          end if
        else if (f%kind == FIELD_REAL) then
          call dset_reals(g, trim(f%dataset), v%r(1, 1:n), d, err)
        else if (f%kind == FIELD_INT) then
          call dset_int32s(g, trim(f%dataset), v%i(1, 1:n), d, err)
        else
          call dset_ids(g, trim(f%dataset), v%l(1, 1:n), d, err)
        end if
        call dataset_attributes(d, trim(f%dataset), comoving, gamma, units, err)
        if (len_trim(f%alias) > 0) call h5_link(g, trim(f%dataset), trim(f%alias), err)
      end associate
    end do
  end subroutine write_fields

  !> ASPH: the IC file's length tensors H become the metrics M = H^-2.
  subroutine read_tensors(file, ndim, n, s, ierr, err)
    use asph_particles, only: allocate_gas_fields, N_NEEDS, NEED_ASPH
    use asph_matrix, only: sym_eigen, sym_function
    integer(hid_t), intent(in) :: file
    integer, intent(in) :: ndim, n
    type(state_t), intent(inout) :: s
    integer, intent(inout) :: ierr, err
    real(dp), allocatable :: h(:, :, :)
    real(dp) :: lam(ndim), vec(ndim, ndim)
    integer :: i
    logical :: tensors(N_NEEDS)
    allocate(h(ndim, ndim, n))
    call read_dset_reals3(file, 'PartType0/SmoothingTensor', h, err)
    if (err /= 0) return
    tensors = .false.
    tensors(NEED_ASPH) = .true.             ! the ASPH fields only; the rest come at the start
    call allocate_gas_fields(s%gas, ndim, tensors)
    do i = 1, n
      call sym_eigen(ndim, 0.5_dp*(h(:, :, i) + transpose(h(:, :, i))), lam, vec)
      if (.not. (minval(lam) > 0.0_dp)) then
        call raise_error(ERR_INPUT, 'IC file: a SmoothingTensor is not positive definite', ierr)
        return
      end if
      s%gas%metric(:, :, i) = sym_function(ndim, vec, 1.0_dp/lam**2)
    end do
  end subroutine read_tensors

  !> H = M^(-1/2) of every particle (asph_htensor's convention).
  function length_tensors(ndim, metric) result(h)
    use asph_htensor, only: length_tensor
    integer, intent(in) :: ndim
    real(dp), intent(in) :: metric(:, :, :)
    real(dp) :: h(ndim, ndim, size(metric, 3))
    integer :: i
    do i = 1, size(metric, 3)
      h(:, :, i) = length_tensor(ndim, metric(:, :, i))
    end do
  end function length_tensors

  !> /PartType1: every allocated dark-matter field with a dataset.
  subroutine write_dm(file, s, dm, err)
    integer(hid_t), intent(in) :: file
    type(state_t), intent(in) :: s
    type(dm_t), intent(inout), target :: dm
    integer, intent(inout) :: err
    integer(hid_t) :: g
    integer :: k
    type(field_view_t) :: views(size(dm_fields))
    do k = 1, size(dm_fields)
      views(k) = dm_view(dm, k)
    end do
    call h5_group(file, 'PartType1', g, err)
    call write_fields(g, s%cfg%ndim, dm%n, dm_fields, views, s%cfg%phys%expanding, s%cfg%hydro%gamma, &
                      run_units(s), err)
    call h5_close_group(g, err)
  end subroutine write_dm

  ! ---------------------------------------------------------------------------- reading
  !> Read an IC file (asph.snapshot.write_ic) into the state: the gas, the dark matter when
  !> the scene has it, and the start time.  The file must match the scene's dimension, box
  !> and boundary; every rank may call this (read-only).
  subroutine read_ic(path, s, ierr)
    character(len=*), intent(in) :: path
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer(hid_t) :: file, g
    integer :: err, e, ndim, d
    integer(int64) :: ival(1), counts(n_types)
    real(dp) :: rval(1), box(3)
    logical :: exists
    character(len=msg_len) :: text
    character(len=:), allocatable :: where

    ierr = 0
    where = 'IC file '''//trim(path)//''''
    inquire(file=trim(path), exist=exists)
    if (.not. exists) then
      call raise_error(ERR_IO, trim(where)//' does not exist (write it with `asph ic SCENE`)', ierr)
      return
    end if
    err = 0
    h5_failed = ''
    call h5_init(err)
    call h5fopen_f(trim(path), H5F_ACC_RDONLY_F, file, e)
    if (err /= 0 .or. e /= 0) then
      call raise_error(ERR_IO, 'cannot open '//trim(where)//' (not an HDF5 file?)', ierr)
      return
    end if
    ndim = s%cfg%ndim
    reading: block
      call h5_open_group(file, 'Header', g, err)
      call read_attr_int64s(g, 'Dimension', ival, err)
      if (err == 0 .and. ival(1) /= ndim) then
        write(text, '(a,i0,a,i0)') trim(where)//' is ', ival(1), 'D; the scene has ndim = ', ndim
        call raise_error(ERR_INPUT, trim(text), ierr)
        exit reading
      end if
      call read_attr_int64s(g, 'NumFilesPerSnapshot', ival, err)
      if (err == 0 .and. ival(1) /= 1) then
        call raise_error(ERR_INPUT, trim(where)//': multi-file IC sets are not supported', ierr)
        exit reading
      end if
      call read_attr_reals(g, 'BoxSize', box, err)
      if (err == 0) then
        do d = 1, ndim
          if (abs(box(d) - s%cfg%box%size(d)) > 1e-12_dp*s%cfg%box%size(d)) then
            write(text, '(a,i0,a,es16.9,a,es16.9)') trim(where)//': BoxSize(', d, ') = ', box(d), &
              ' differs from the scene''s box size ', s%cfg%box%size(d)
            call raise_error(ERR_INPUT, trim(text), ierr)
            exit reading
          end if
        end do
      end if
      call read_attr_int64s(g, 'Periodic', ival, err)
      if (err == 0 .and. ((ival(1) /= 0) .neqv. s%cfg%box%periodic)) then
        call raise_error(ERR_INPUT, trim(where)//': Periodic differs from the scene''s &box periodic', ierr)
        exit reading
      end if
      if (s%cfg%phys%expanding) then   ! SWIFT's Time is the cosmic time
        call read_attr_reals(g, 'Scale-factor', rval, err)
      else
        call read_attr_reals(g, 'Time', rval, err)
      end if
      call read_attr_int64s(g, 'NumPart_ThisFile', counts, err)
      call h5_close_group(g, err)
      if (err /= 0) exit reading
      s%t = rval(1)
      s%dt = 0.0_dp
      s%step = 0
      s%forces_ready = .false.

      if (s%cfg%phys%gas) then
        if (counts(1) < 1) then
          call raise_error(ERR_INPUT, trim(where)//' has no gas particles, and the scene has hydro', ierr)
          exit reading
        end if
        call allocate_gas(s%gas, ndim, int(counts(1)))
        call read_part(file, 'PartType0', ndim, int(counts(1)), s%gas%x, s%gas%v, s%gas%m, s%gas%id, ierr, err, &
                       s%gas%u, s%gas%h)
        if (ierr /= 0 .or. err /= 0) exit reading
        if (s%cfg%phys%anisotropic .and. h5_exists(file, 'PartType0/SmoothingTensor', err)) then
          call read_tensors(file, ndim, int(counts(1)), s, ierr, err)
          if (ierr /= 0 .or. err /= 0) exit reading
        end if
      else if (counts(1) > 0) then
        call raise_error(ERR_INPUT, trim(where)//' has gas particles, and the scene has hydro = ''none''', ierr)
        exit reading
      end if
      if (s%cfg%phys%dark_matter) then
        if (counts(2) < 1) then
          call raise_error(ERR_INPUT, trim(where)//' has no dark-matter particles, and the scene has '// &
                           'dark_matter = .true.', ierr)
          exit reading
        end if
        call allocate_dm(s%dm, ndim, int(counts(2)))
        call read_part(file, 'PartType1', ndim, int(counts(2)), s%dm%x, s%dm%v, s%dm%m, s%dm%id, ierr, err)
      else if (counts(2) > 0) then
        call raise_error(ERR_INPUT, trim(where)//' has dark-matter particles, and the scene has '// &
                         'dark_matter = .false.', ierr)
        exit reading
      end if
    end block reading
    call h5fclose_f(file, e)
    if (ierr == 0 .and. err /= 0) then
      call raise_error(ERR_IO, 'cannot read '//trim(where)//': HDF5 error at '//trim(h5_failed), ierr)
    end if
  end subroutine read_ic

  !> The datasets of one particle type; u and h for gas.
  subroutine read_part(file, group, ndim, n, x, v, m, id, ierr, err, u, h)
    integer(hid_t), intent(in) :: file
    character(len=*), intent(in) :: group
    integer, intent(in) :: ndim, n
    real(dp), intent(inout) :: x(:, :), v(:, :), m(:)
    integer(i8), intent(inout) :: id(:)
    integer, intent(inout) :: ierr, err
    real(dp), intent(inout), optional :: u(:), h(:)
    real(dp), allocatable :: buf(:, :)
    call read_vector(group//'/Coordinates', x)
    call read_vector(group//'/Velocities', v)
    if (check_shape(group//'/Masses', 1, [n])) call read_dset_reals(file, group//'/Masses', m, err)
    if (check_shape(group//'/ParticleIDs', 1, [n])) call read_dset_int64s(file, group//'/ParticleIDs', id, err)
    if (present(u)) then
      if (check_shape(group//'/InternalEnergy', 1, [n])) call read_dset_reals(file, group//'/InternalEnergy', u, err)
    end if
    if (present(h)) then
      if (check_shape(group//'/SmoothingLength', 1, [n])) &
        call read_dset_reals(file, group//'/SmoothingLength', h, err)
    end if

  contains

    subroutine read_vector(name, out)
      character(len=*), intent(in) :: name
      real(dp), intent(inout) :: out(:, :)
      integer :: rank
      integer(hsize_t) :: dims(3)
      if (ierr /= 0 .or. err /= 0) return
      call read_dset_shape(file, name, rank, dims, err)
      if (err /= 0) return
      if (rank /= 2 .or. dims(1) < ndim .or. dims(1) > 3 .or. dims(2) /= n) then
        call bad_shape(name)
        return
      end if
      allocate(buf(dims(1), n))
      call read_dset_reals2(file, name, buf, err)
      if (err == 0) out = buf(1:ndim, :)
      deallocate(buf)
    end subroutine read_vector

    logical function check_shape(name, want_rank, want)
      character(len=*), intent(in) :: name
      integer, intent(in) :: want_rank, want(:)
      integer :: rank
      integer(hsize_t) :: dims(3)
      check_shape = .false.
      if (ierr /= 0 .or. err /= 0) return
      call read_dset_shape(file, name, rank, dims, err)
      if (err /= 0) return
      if (rank /= want_rank .or. any(dims(1:want_rank) /= int(want, hsize_t))) then
        call bad_shape(name)
        return
      end if
      check_shape = .true.
    end function check_shape

    subroutine bad_shape(name)
      character(len=*), intent(in) :: name
      character(len=msg_len) :: text
      write(text, '(a,i0,a)') 'IC file: dataset /'//name//' has the wrong shape for ', n, ' particles'
      call raise_error(ERR_INPUT, trim(text), ierr)
    end subroutine bad_shape
  end subroutine read_part

  ! ---------------------------------------------------------------------------- helpers
  !> The resolved scene as the engine writes it (asph_scene's write_resolved_scene), as text.
  !> `scratch` is a file name this routine may create and removes again.
  subroutine resolved_scene_text(cfg, scratch, text, ierr)
    type(config_t), intent(in) :: cfg
    character(len=*), intent(in) :: scratch
    character(len=:), allocatable, intent(out) :: text
    integer, intent(out) :: ierr
    call write_resolved_scene(scratch, cfg, ierr)
    if (ierr /= 0) return
    call read_text_file(scratch, text, ierr)
    call delete_file(scratch)
  end subroutine resolved_scene_text

  !> The whole content of a text file.
  subroutine read_text_file(path, text, ierr)
    character(len=*), intent(in) :: path
    character(len=:), allocatable, intent(out) :: text
    integer, intent(out) :: ierr
    integer :: unit, ios, nbytes
    character(len=msg_len) :: iom
    ierr = 0
    open(newunit=unit, file=path, access='stream', form='unformatted', action='read', status='old', &
         iostat=ios, iomsg=iom)
    if (ios /= 0) then
      call raise_error(ERR_IO, 'cannot read '''//path//''': '//trim(iom), ierr)
      return
    end if
    inquire(unit=unit, size=nbytes)
    allocate(character(len=max(0, nbytes)) :: text)
    if (nbytes > 0) read(unit, iostat=ios, iomsg=iom) text
    close(unit)
    if (ios /= 0) call raise_error(ERR_IO, 'cannot read '''//path//''': '//trim(iom), ierr)
  end subroutine read_text_file

  subroutine delete_file(path)
    character(len=*), intent(in) :: path
    integer :: unit, ios
    open(newunit=unit, file=path, status='old', iostat=ios)
    if (ios == 0) close(unit, status='delete', iostat=ios)
  end subroutine delete_file
end module asph_snapshot
