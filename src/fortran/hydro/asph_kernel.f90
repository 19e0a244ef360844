!> The Gaussian kernel, truncated at eta = 3 and renormalised (PHYSICS.md §2.1).
!>
!>   W(r, h) = C_D / h^D exp(-r^2/h^2),   r < 3h,
!>   C_D = pi^(-D/2) / (1 - f_D),  f_D = the mass fraction of the Gaussian beyond eta = 3,
!>   grad_i W = -2/h^2 W (x_i - x_j).
!> Here h is not the standard deviation: sigma_Gauss = h/sqrt(2).
module asph_kernel
  use asph_kinds, only: dp, pi, sqrt_pi
  implicit none
  private
  public :: eta_max, eta_max2, kernel_norm, kernel_w, kernel_w_grad_factor

  real(dp), parameter :: eta_max = 3.0_dp
  real(dp), parameter :: eta_max2 = eta_max*eta_max

contains

  !> C_D of eq. (2.1): pi^(-D/2) divided by the mass fraction inside eta = 3.
  real(dp) pure function kernel_norm(ndim)
    integer, intent(in) :: ndim
    real(dp) :: outside
    select case (ndim)
    case (1)
      outside = erfc(eta_max)
    case (2)
      outside = exp(-eta_max2)
    case default
      outside = erfc(eta_max) + 2.0_dp*eta_max/sqrt_pi*exp(-eta_max2)
    end select
    kernel_norm = pi**(-0.5_dp*ndim)/(1.0_dp - outside)
  end function kernel_norm

  !> W(r, h) for r^2 = r2, given C_D/h^D (norm_h) and 1/h^2 (inv_h2).
  real(dp) pure elemental function kernel_w(r2, norm_h, inv_h2)
    real(dp), intent(in) :: r2, norm_h, inv_h2
    real(dp) :: q2
    q2 = r2*inv_h2
    if (q2 < eta_max2) then
      kernel_w = norm_h*exp(-q2)
    else
      kernel_w = 0.0_dp
    end if
  end function kernel_w

  !> The factor g such that grad_i W(x_ij, h) = g * x_ij: g = -2 W / h^2.
  real(dp) pure elemental function kernel_w_grad_factor(w, inv_h2)
    real(dp), intent(in) :: w, inv_h2
    kernel_w_grad_factor = -2.0_dp*w*inv_h2
  end function kernel_w_grad_factor
end module asph_kernel
