!> Artificial viscosity (namelist group `&viscosity`): the Monaghan (1992) pair term
!> Pi_ij of PHYSICS.md §2.5.
module asph_viscosity
  use asph_kinds, only: dp, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: viscosity_params_t, read_viscosity_nml, write_viscosity_nml, monaghan_pi

  type :: viscosity_params_t
    real(dp) :: alpha = 1.0_dp   !< linear (bulk) coefficient
    real(dp) :: beta = 2.0_dp    !< quadratic (von Neumann-Richtmyer) coefficient
    real(dp) :: eps2 = 0.01_dp   !< eps^2: keeps mu finite for close pairs
  end type viscosity_params_t

contains

  subroutine read_viscosity_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(viscosity_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: alpha, beta, eps2
    integer :: ios
    character(len=msg_len) :: iom
    namelist /viscosity/ alpha, beta, eps2
    alpha = p%alpha
    beta = p%beta
    eps2 = p%eps2
    ierr = 0
    rewind(unit)
    read(unit, nml=viscosity, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &viscosity: '//trim(iom), ierr)
      return
    end if
    if (alpha < 0.0_dp .or. beta < 0.0_dp .or. .not. (eps2 > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &viscosity: alpha and beta must be >= 0 and eps2 > 0', ierr)
      return
    end if
    p = viscosity_params_t(alpha, beta, eps2)
  end subroutine read_viscosity_nml

  subroutine write_viscosity_nml(unit, p)
    integer, intent(in) :: unit
    type(viscosity_params_t), intent(in) :: p
    real(dp) :: alpha, beta, eps2
    namelist /viscosity/ alpha, beta, eps2
    alpha = p%alpha
    beta = p%beta
    eps2 = p%eps2
    write(unit, nml=viscosity)
  end subroutine write_viscosity_nml

  !> Monaghan's Pi_ij for an approaching pair (eq. 2.5); zero for a receding one.
  !>   mu = h_ij (v_ij . x_ij) / (r^2 + eps^2 h_ij^2),  Pi = (-alpha c_ij mu + beta mu^2) / rho_ij
  !> `mu` returns |mu| for the Courant condition.
  pure subroutine monaghan_pi(p, vdotx, r2, h_ij, c_ij, rho_ij, pi_ij, mu)
    type(viscosity_params_t), intent(in) :: p
    real(dp), intent(in) :: vdotx, r2, h_ij, c_ij, rho_ij
    real(dp), intent(out) :: pi_ij, mu
    if (vdotx < 0.0_dp) then
      mu = h_ij*vdotx/(r2 + p%eps2*h_ij*h_ij)
      pi_ij = (-p%alpha*c_ij*mu + p%beta*mu*mu)/rho_ij
      mu = -mu
    else
      mu = 0.0_dp
      pi_ij = 0.0_dp
    end if
  end subroutine monaghan_pi
end module asph_viscosity
