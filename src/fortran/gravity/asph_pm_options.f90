!> The scene's namelist group `&pm`: the PM solver's options (PHYSICS.md §9), apart from
!> the solver so that the configuration (asph_scene) reads them without the FFT layer.
module asph_pm_options
  use asph_kinds, only: msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: pm_params_t, read_pm_nml, write_pm_nml

  !> The scene's namelist group `&pm` (always read and checked; used only when gravity = 'pm').
  type :: pm_params_t
    integer :: n_mesh = 64          !< mesh points per dimension
    integer :: gradient_order = 4   !< finite-difference gradient: 4 or 2 points
    character(len=8) :: assignment = 'cic'   !< mass assignment and interpolation: 'cic' or 'tsc'
  end type pm_params_t

contains

  subroutine read_pm_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(pm_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    integer :: n_mesh, gradient_order, ios
    character(len=8) :: assignment
    character(len=msg_len) :: iom
    namelist /pm/ n_mesh, gradient_order, assignment
    n_mesh = p%n_mesh
    gradient_order = p%gradient_order
    assignment = p%assignment
    ierr = 0
    rewind(unit)
    read(unit, nml=pm, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &pm: '//trim(iom), ierr)
      return
    end if
    if (n_mesh < 4 .or. n_mesh > 32768) then
      call raise_error(ERR_INPUT, 'scene group &pm: n_mesh must lie in [4, 32768]', ierr)
      return
    end if
    if (gradient_order /= 2 .and. gradient_order /= 4) then
      call raise_error(ERR_INPUT, 'scene group &pm: gradient_order must be 2 or 4', ierr)
      return
    end if
    if (assignment /= 'cic' .and. assignment /= 'tsc') then
      call raise_error(ERR_INPUT, "scene group &pm: assignment must be 'cic' or 'tsc'", ierr)
      return
    end if
    p = pm_params_t(n_mesh, gradient_order, assignment)
  end subroutine read_pm_nml

  subroutine write_pm_nml(unit, p)
    integer, intent(in) :: unit
    type(pm_params_t), intent(in) :: p
    integer :: n_mesh, gradient_order
    character(len=8) :: assignment
    namelist /pm/ n_mesh, gradient_order, assignment
    n_mesh = p%n_mesh
    gradient_order = p%gradient_order
    assignment = p%assignment
    write(unit, nml=pm)
  end subroutine write_pm_nml
end module asph_pm_options
