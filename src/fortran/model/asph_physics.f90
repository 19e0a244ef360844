!> The scene's choice of physics (namelist group `&physics`): which operators exist.
!>
!> "Simulate only what the scene calls for": the engine builds its operators from this
!> and nothing else is allocated or run (DESIGN.md).
module asph_physics
  use asph_kinds, only: name_len, msg_len
  use asph_text, only: lower_case
  use asph_errors, only: ERR_INPUT, ERR_UNAVAILABLE, raise_error
  implicit none
  private
  public :: physics_t, read_physics_nml, write_physics_nml, describe_physics, resolve_physics

  !> The choices as enumerations (the only form the engine compares).
  integer, parameter, public :: HYDRO_NONE = 0, HYDRO_SPH = 1, HYDRO_ASPH = 2
  integer, parameter, public :: VISC_NONE = 0, VISC_MONAGHAN = 1, VISC_SHOCK_TRACKING = 2
  integer, parameter, public :: GRAVITY_NONE = 0, GRAVITY_PM = 1, GRAVITY_SHEETS = 2

  !> The namelist's strings (kept for reading, writing and describing the scene) and, resolved
  !> from them once by resolve_physics, the flags the engine reads.  Nothing outside this
  !> module compares the strings.
  type :: physics_t
    character(len=name_len) :: hydro = 'sph'           !< 'sph' | 'asph' | 'none'
    character(len=name_len) :: viscosity = 'monaghan'  !< 'monaghan' | 'shock_tracking' | 'none'
    character(len=name_len) :: gravity = 'none'        !< 'pm' | 'sheets' (1D exact) | 'none'
    character(len=name_len) :: expansion = 'none'      !< 'eds' | 'none'
    logical :: dark_matter = .false.
    ! resolved (defaults match the strings' defaults)
    integer :: hydro_kind = HYDRO_SPH
    integer :: visc_kind = VISC_MONAGHAN
    integer :: gravity_kind = GRAVITY_NONE
    logical :: gas = .true.            !< there is gas (hydro /= 'none')
    logical :: anisotropic = .false.   !< ASPH: tensor H (PHYSICS.md §3)
    logical :: viscous = .true.        !< an artificial viscosity acts (viscosity /= 'none')
    logical :: switched = .false.      !< the shock-tracking switch (PHYSICS.md §4)
    logical :: gravitating = .false.   !< any self-gravity (gravity /= 'none')
    logical :: pm = .false.            !< periodic particle-mesh gravity
    logical :: sheets = .false.        !< the 1D exact sheet gravity
    logical :: expanding = .false.     !< Einstein-de Sitter expansion, times are scale factors
  end type physics_t

contains

  subroutine read_physics_nml(unit, phys, ierr)
    integer, intent(in) :: unit
    type(physics_t), intent(inout) :: phys
    integer, intent(out) :: ierr
    character(len=name_len) :: hydro, viscosity, gravity, expansion
    logical :: dark_matter
    integer :: ios
    character(len=msg_len) :: iom
    namelist /physics/ hydro, viscosity, gravity, expansion, dark_matter
    hydro = phys%hydro
    viscosity = phys%viscosity
    gravity = phys%gravity
    expansion = phys%expansion
    dark_matter = phys%dark_matter
    ierr = 0
    rewind(unit)
    read(unit, nml=physics, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &physics: '//trim(iom), ierr)
      return
    end if
    phys%hydro = lower_case(hydro)
    phys%viscosity = lower_case(viscosity)
    phys%gravity = lower_case(gravity)
    phys%expansion = lower_case(expansion)
    phys%dark_matter = dark_matter
    call check_choice('hydro', phys%hydro, [character(len=name_len) :: 'sph', 'asph', 'none'], &
                      [character(len=name_len) ::], ierr)
    if (ierr /= 0) return
    call check_choice('viscosity', phys%viscosity, [character(len=name_len) :: 'monaghan', 'shock_tracking', &
                      'none'], [character(len=name_len) ::], ierr)
    if (ierr /= 0) return
    call check_choice('gravity', phys%gravity, [character(len=name_len) :: 'pm', 'sheets', 'none'], &
                      [character(len=name_len) ::], ierr)
    if (ierr /= 0) return
    call check_choice('expansion', phys%expansion, [character(len=name_len) :: 'eds', 'none'], &
                      [character(len=name_len) ::], ierr)
    if (ierr /= 0) return
    if (phys%hydro == 'none' .and. .not. phys%dark_matter) then
      call raise_error(ERR_INPUT, 'scene group &physics: hydro = ''none'' and no dark matter: nothing to simulate', ierr)
      return
    end if
    call resolve_physics(phys)
  end subroutine read_physics_nml

  !> Set the enumerations and flags from the (checked, lower-case) strings.
  subroutine resolve_physics(phys)
    type(physics_t), intent(inout) :: phys
    select case (phys%hydro)
    case ('asph')
      phys%hydro_kind = HYDRO_ASPH
    case ('sph')
      phys%hydro_kind = HYDRO_SPH
    case default
      phys%hydro_kind = HYDRO_NONE
    end select
    select case (phys%viscosity)
    case ('shock_tracking')
      phys%visc_kind = VISC_SHOCK_TRACKING
    case ('monaghan')
      phys%visc_kind = VISC_MONAGHAN
    case default
      phys%visc_kind = VISC_NONE
    end select
    select case (phys%gravity)
    case ('pm')
      phys%gravity_kind = GRAVITY_PM
    case ('sheets')
      phys%gravity_kind = GRAVITY_SHEETS
    case default
      phys%gravity_kind = GRAVITY_NONE
    end select
    phys%gas = phys%hydro_kind /= HYDRO_NONE
    phys%anisotropic = phys%hydro_kind == HYDRO_ASPH
    phys%viscous = phys%visc_kind /= VISC_NONE
    phys%switched = phys%visc_kind == VISC_SHOCK_TRACKING
    phys%gravitating = phys%gravity_kind /= GRAVITY_NONE
    phys%pm = phys%gravity_kind == GRAVITY_PM
    phys%sheets = phys%gravity_kind == GRAVITY_SHEETS
    phys%expanding = phys%expansion == 'eds'
  end subroutine resolve_physics

  subroutine write_physics_nml(unit, phys)
    integer, intent(in) :: unit
    type(physics_t), intent(in) :: phys
    character(len=name_len) :: hydro, viscosity, gravity, expansion
    logical :: dark_matter
    namelist /physics/ hydro, viscosity, gravity, expansion, dark_matter
    hydro = phys%hydro
    viscosity = phys%viscosity
    gravity = phys%gravity
    expansion = phys%expansion
    dark_matter = phys%dark_matter
    write(unit, nml=physics)
  end subroutine write_physics_nml

  !> One line naming the active operators, for the log and the snapshot header.
  function describe_physics(phys) result(text)
    type(physics_t), intent(in) :: phys
    character(len=200) :: text
    text = 'hydro='//trim(phys%hydro)//' viscosity='//trim(phys%viscosity)//' gravity='// &
           trim(phys%gravity)//' expansion='//trim(phys%expansion)
    if (phys%dark_matter) then
      text = trim(text)//' dark_matter=yes'
    else
      text = trim(text)//' dark_matter=no'
    end if
  end function describe_physics

  subroutine check_choice(key, value, valid, later, ierr)
    character(len=*), intent(in) :: key, value
    character(len=*), intent(in) :: valid(:), later(:)   ! assumed length: [character(len=name_len) ::] is empty
    integer, intent(out) :: ierr
    integer :: k
    character(len=msg_len) :: text
    ierr = 0
    if (any(valid == value)) return
    if (any(later == value)) then
      call raise_error(ERR_UNAVAILABLE, 'scene group &physics: '//key//' = '''//trim(value)// &
                       ''' is not available yet', ierr)
      return
    end if
    text = 'scene group &physics: '//key//' = '''//trim(value)//''' is not a valid choice; valid:'
    do k = 1, size(valid)
      text = trim(text)//' '''//trim(valid(k))//''''
    end do
    call raise_error(ERR_INPUT, trim(text), ierr)
  end subroutine check_choice
end module asph_physics
