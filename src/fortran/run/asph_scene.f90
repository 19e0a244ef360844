!> Reading a scene file (a Fortran namelist file, DESIGN.md) into the run configuration.
!>
!> Each physics module owns its group and its defaults; this module only opens the file,
!> reads `&scene`, asks each module to read its group, and refuses groups nobody knows.
!> The Python driver reads the same files with f90nml and writes the resolved scene that
!> the engine reads here, so both drivers go through this one reader.
module asph_scene
  use asph_kinds, only: dp, name_len, msg_len, path_len
  use asph_text, only: lower_case
  use asph_errors, only: ERR_INPUT, ERR_IO, raise_error
  use asph_box, only: box_t, read_box_nml, write_box_nml
  use asph_physics, only: physics_t, read_physics_nml, write_physics_nml
  use asph_hydro, only: hydro_params_t, read_hydro_nml, write_hydro_nml
  use asph_smoothing, only: smoothing_params_t, read_smoothing_nml, write_smoothing_nml
  use asph_viscosity, only: viscosity_params_t, read_viscosity_nml, write_viscosity_nml
  use asph_clock, only: time_params_t, read_time_nml, write_time_nml
  use asph_neighbours, only: neighbour_params_t, read_neighbours_nml, write_neighbours_nml
  use asph_htensor, only: asph_params_t, read_asph_nml, write_asph_nml
  use asph_pm_options, only: pm_params_t, read_pm_nml, write_pm_nml
  use asph_cosmology, only: cosmology_params_t, read_cosmology_nml, write_cosmology_nml
  implicit none
  private
  public :: config_t, read_scene, write_resolved_scene

  !> Groups the engine reads, and groups only the Python driver reads (initial conditions,
  !> output); a group in neither list is an error.
  character(len=16), parameter :: engine_groups(12) = [character(len=16) :: 'scene', 'box', &
    'physics', 'hydro', 'smoothing', 'asph', 'viscosity', 'neighbours', 'time', 'output', &
    'pm', 'cosmology']
  character(len=16), parameter :: driver_groups(8) = [character(len=16) :: 'shocktube', &
    'zeldovich', 'linear_mode', 'noh', 'sedov', 'gaussian_field', 'ic_file', 'study']

  type :: config_t
    character(len=name_len) :: name = 'unnamed'
    integer :: ndim = 1
    character(len=name_len) :: ic = 'shocktube'
    character(len=path_len) :: ic_file = 'ic.h5'
    character(len=path_len) :: snapshot_prefix = 'snap'
    logical :: figure = .true.
    !> checkpoints (docs/restart.md): every so many wall seconds and/or steps (0: never),
    !> and at every output time
    real(dp) :: checkpoint_every = 0.0_dp
    integer :: checkpoint_steps = 0
    logical :: checkpoint_at_outputs = .false.
    type(box_t) :: box
    type(physics_t) :: phys
    type(hydro_params_t) :: hydro
    type(smoothing_params_t) :: smoothing
    type(viscosity_params_t) :: visc
    type(neighbour_params_t) :: neighbours
    type(asph_params_t) :: asph
    type(time_params_t) :: time
    type(pm_params_t) :: pm
    type(cosmology_params_t) :: cosmo
  end type config_t

contains

  subroutine read_scene(path, cfg, ierr)
    character(len=*), intent(in) :: path
    type(config_t), intent(out) :: cfg
    integer, intent(out) :: ierr
    integer :: unit, ios
    character(len=msg_len) :: iom

    ierr = 0
    open(newunit=unit, file=path, status='old', action='read', iostat=ios, iomsg=iom)
    if (ios /= 0) then
      call raise_error(ERR_IO, 'cannot open scene '''//trim(path)//''': '//trim(iom), ierr)
      return
    end if
    call check_group_names(unit, path, ierr)
    if (ierr == 0) call read_scene_nml(unit, cfg, ierr)
    if (ierr == 0) then
      cfg%box%ndim = cfg%ndim
      call read_box_nml(unit, cfg%box, ierr)
    end if
    if (ierr == 0) call read_physics_nml(unit, cfg%phys, ierr)
    if (ierr == 0) call read_hydro_nml(unit, cfg%hydro, ierr)
    if (ierr == 0) call read_smoothing_nml(unit, cfg%smoothing, cfg%ndim, ierr)
    if (ierr == 0) call read_viscosity_nml(unit, cfg%visc, ierr)
    if (ierr == 0) call read_neighbours_nml(unit, cfg%neighbours, ierr)
    if (ierr == 0) call read_asph_nml(unit, cfg%asph, ierr)
    if (ierr == 0) call read_time_nml(unit, cfg%time, ierr)
    if (ierr == 0) call read_output_nml(unit, cfg, ierr)
    if (ierr == 0) call read_pm_nml(unit, cfg%pm, ierr)
    if (ierr == 0) call read_cosmology_nml(unit, cfg%cosmo, ierr)
    close(unit)
    if (ierr == 0) call check_gravity_and_expansion(cfg, ierr)
  end subroutine read_scene

  !> What PM gravity and the EdS background need of the rest of the scene.
  subroutine check_gravity_and_expansion(cfg, ierr)
    type(config_t), intent(in) :: cfg
    integer, intent(out) :: ierr
    character(len=msg_len) :: text
    integer :: d, k
    ierr = 0
    if (cfg%phys%sheets) then
      if (cfg%ndim /= 1 .or. .not. cfg%box%periodic) then
        call raise_error(ERR_INPUT, 'scene: gravity = ''sheets'' (exact plane-parallel gravity) is for a '// &
                         'periodic 1D box', ierr)
        return
      end if
    end if
    if (cfg%phys%pm) then
      if (.not. cfg%box%periodic) then
        call raise_error(ERR_INPUT, 'scene: gravity = ''pm'' needs a periodic box (&box periodic = .true.)', ierr)
        return
      end if
      do d = 2, cfg%ndim
        if (cfg%box%size(d) /= cfg%box%size(1)) then
          call raise_error(ERR_INPUT, 'scene: gravity = ''pm'' needs a cubic box (&box size equal in '// &
                           'every dimension)', ierr)
          return
        end if
      end do
    end if
    if (.not. cfg%phys%expanding) then
      if (cfg%time%a_start /= 0.0_dp) then
        call raise_error(ERR_INPUT, 'scene: &time a_start is a scale factor, used only with expansion = ''eds''', ierr)
      end if
      return
    end if
    ! EdS: code units of PHYSICS.md §1.6 and scale factors as times
    do d = 1, cfg%ndim
      if (cfg%box%size(d) /= 1.0_dp) then
        call raise_error(ERR_INPUT, 'scene: expansion = ''eds'' uses the code units of PHYSICS.md 1.6: '// &
                         '&box size must be 1 (the physical size is &cosmology box_mpc)', ierr)
        return
      end if
    end do
    if (.not. (cfg%time%a_start > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene: expansion = ''eds'' needs &time a_start, the scale factor of the '// &
                       'initial conditions (t_end and outputs are scale factors too)', ierr)
      return
    end if
    do k = 1, size(cfg%time%outputs)
      if (cfg%time%outputs(k) >= 0.0_dp .and. cfg%time%outputs(k) < cfg%time%a_start) then
        write(text, '(a,es12.5e3,a,es12.5e3,a)') 'scene: &time outputs: scale factor ', cfg%time%outputs(k), &
          ' precedes a_start = ', cfg%time%a_start, ' (with expansion = ''eds'' outputs are scale factors)'
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
    end do
    if (cfg%phys%gas .and. abs(cfg%hydro%gamma - 5.0_dp/3.0_dp) > 1.0e-12_dp) then
      write(text, '(a,es12.5,a)') 'scene: expansion = ''eds'' with gas needs &hydro gamma = 5/3 (got ', &
        cfg%hydro%gamma, '): only then is the hydro kick factor the drift factor (PHYSICS.md 1.3-1.4)'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    if (abs(cfg%cosmo%omega_b + cfg%cosmo%omega_dm - 1.0_dp) > 1.0e-12_dp) then
      call raise_error(ERR_INPUT, 'scene: &cosmology omega_b + omega_dm must be 1 (Einstein-de Sitter)', ierr)
      return
    end if
    if (.not. cfg%phys%gas .and. cfg%cosmo%omega_b /= 0.0_dp) then
      call raise_error(ERR_INPUT, 'scene: hydro = ''none'' (no gas) needs &cosmology omega_b = 0, omega_dm = 1', ierr)
      return
    end if
    if (.not. cfg%phys%dark_matter .and. cfg%cosmo%omega_dm /= 0.0_dp) then
      call raise_error(ERR_INPUT, 'scene: no dark matter needs &cosmology omega_dm = 0, omega_b = 1', ierr)
      return
    end if
    if (cfg%phys%gas .and. cfg%phys%dark_matter .and. &
        .not. (cfg%cosmo%omega_b > 0.0_dp .and. cfg%cosmo%omega_dm > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene: gas and dark matter need &cosmology omega_b > 0 and omega_dm > 0', ierr)
      return
    end if
  end subroutine check_gravity_and_expansion

  subroutine read_scene_nml(unit, cfg, ierr)
    integer, intent(in) :: unit
    type(config_t), intent(inout) :: cfg
    integer, intent(out) :: ierr
    character(len=name_len) :: name, ic
    character(len=path_len) :: ic_file
    integer :: ndim, ios
    character(len=msg_len) :: iom
    namelist /scene/ name, ndim, ic, ic_file
    name = cfg%name
    ndim = cfg%ndim
    ic = cfg%ic
    ic_file = cfg%ic_file
    ierr = 0
    rewind(unit)
    read(unit, nml=scene, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &scene: '//trim(iom), ierr)
      return
    end if
    if (ndim < 1 .or. ndim > 3) then
      write(iom, '(a,i0,a)') 'scene group &scene: ndim = ', ndim, ' is not 1, 2 or 3'
      call raise_error(ERR_INPUT, trim(iom), ierr)
      return
    end if
    cfg%name = name
    cfg%ndim = ndim
    cfg%ic = ic
    cfg%ic_file = ic_file
  end subroutine read_scene_nml

  subroutine read_output_nml(unit, cfg, ierr)
    integer, intent(in) :: unit
    type(config_t), intent(inout) :: cfg
    integer, intent(out) :: ierr
    character(len=path_len) :: snapshot_prefix
    logical :: figure, checkpoint_at_outputs
    real(dp) :: checkpoint_every
    integer :: ios, checkpoint_steps
    character(len=msg_len) :: iom
    namelist /output/ snapshot_prefix, figure, checkpoint_every, checkpoint_steps, checkpoint_at_outputs
    snapshot_prefix = cfg%snapshot_prefix
    figure = cfg%figure
    checkpoint_every = cfg%checkpoint_every
    checkpoint_steps = cfg%checkpoint_steps
    checkpoint_at_outputs = cfg%checkpoint_at_outputs
    ierr = 0
    rewind(unit)
    read(unit, nml=output, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &output: '//trim(iom), ierr)
      return
    end if
    if (.not. (checkpoint_every >= 0.0_dp) .or. checkpoint_steps < 0) then
      call raise_error(ERR_INPUT, 'scene group &output: checkpoint_every and checkpoint_steps must be >= 0', ierr)
      return
    end if
    cfg%snapshot_prefix = snapshot_prefix
    cfg%figure = figure
    cfg%checkpoint_every = checkpoint_every
    cfg%checkpoint_steps = checkpoint_steps
    cfg%checkpoint_at_outputs = checkpoint_at_outputs
  end subroutine read_output_nml

  !> Every '&name' at the start of a line must be a known group.
  subroutine check_group_names(unit, path, ierr)
    integer, intent(in) :: unit
    character(len=*), intent(in) :: path
    integer, intent(out) :: ierr
    character(len=1024) :: line
    character(len=64) :: group
    integer :: ios, k
    ierr = 0
    rewind(unit)
    do
      read(unit, '(a)', iostat=ios) line
      if (ios /= 0) exit
      line = adjustl(line)
      if (line(1:1) /= '&' .or. len_trim(line) < 2) cycle
      k = scan(line(2:), ' ,/!')
      if (k == 0) then
        group = line(2:)
      else
        group = line(2:k)
      end if
      group = lower_case(group)
      if (trim(group) == 'end') cycle
      if (any(engine_groups == group) .or. any(driver_groups == group)) cycle
      call raise_error(ERR_INPUT, 'scene '''//trim(path)//''': unknown group &'//trim(group), ierr)
      return
    end do
  end subroutine check_group_names

  !> Write the groups the engine owns, with every value it will use.
  subroutine write_resolved_scene(path, cfg, ierr)
    character(len=*), intent(in) :: path
    type(config_t), intent(in) :: cfg
    integer, intent(out) :: ierr
    integer :: unit, ios
    character(len=msg_len) :: iom
    character(len=name_len) :: name, ic
    character(len=path_len) :: ic_file
    integer :: ndim
    namelist /scene/ name, ndim, ic, ic_file
    ierr = 0
    open(newunit=unit, file=path, status='replace', action='write', iostat=ios, iomsg=iom)
    if (ios /= 0) then
      call raise_error(ERR_IO, 'cannot write '''//trim(path)//''': '//trim(iom), ierr)
      return
    end if
    name = cfg%name
    ndim = cfg%ndim
    ic = cfg%ic
    ic_file = cfg%ic_file
    write(unit, nml=scene)
    call write_box_nml(unit, cfg%box)
    call write_physics_nml(unit, cfg%phys)
    call write_hydro_nml(unit, cfg%hydro)
    call write_smoothing_nml(unit, cfg%smoothing)
    call write_viscosity_nml(unit, cfg%visc)
    call write_neighbours_nml(unit, cfg%neighbours)
    call write_asph_nml(unit, cfg%asph)
    call write_time_nml(unit, cfg%time)
    call write_pm_nml(unit, cfg%pm)
    call write_cosmology_nml(unit, cfg%cosmo)
    close(unit)
  end subroutine write_resolved_scene
end module asph_scene
