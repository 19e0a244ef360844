!> The hydro flavour's pair interactions (asph_flavour is the rest of the flavour interface):
!> the pair kernel, its gradient and the viscosity's mu, selected on the flavour `kind`
!> (physics_t%hydro_kind).  Included into asph_hydro's `contains` so that the pair loops
!> call them inline, as SWIFT's hydro/<flavour>/hydro_iact.h headers are (gfortran inlines
!> nothing across modules without LTO).  A new flavour adds its case here too
!> (docs/DESIGN.md, "Hydro flavours").  The including module provides: dp, max_dim
!> (asph_kinds), box_t, gas_t, HYDRO_ASPH, eta_max2, kernel_w_grad_factor, sym_quadratic.
!> The small pieces of geometry every pair needs (the nearest image in the pair loops, x^T M x
!> and the Gaussian here) are written out rather than called from asph_box, asph_matrix and
!> asph_kernel: as calls (gfortran inlines only tiny procedures, and none across modules)
!> they were 40 % of a 2D ASPH step (docs/timebins.md, "The pair arithmetic").  Each is the
!> same arithmetic as its original, bit for bit.

  !> The pair kernel W_ij = (W_i(x_ij) + W_j(x_ij))/2 (eq. 2.3 / 3.2) at dx = x_i - x_j.
  pure real(dp) function flavour_pair_w(kind, ndim, gas, i, j, dx, norm_h, inv_h2) result(w)
    integer, intent(in) :: kind, ndim, i, j
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: dx(max_dim)
    real(dp), intent(in), contiguous :: norm_h(:), inv_h2(:)
    real(dp) :: r2, q2i, q2j
    integer :: d
    select case (kind)
    case (HYDRO_ASPH)
      if (ndim == 2) then     ! x^T M x: asph_matrix's sym_quadratic, written out to inline
        q2i = gas%metric(1, 1, i)*dx(1)*dx(1) + 2.0_dp*gas%metric(1, 2, i)*dx(1)*dx(2) + &
              gas%metric(2, 2, i)*dx(2)*dx(2)
        q2j = gas%metric(1, 1, j)*dx(1)*dx(1) + 2.0_dp*gas%metric(1, 2, j)*dx(1)*dx(2) + &
              gas%metric(2, 2, j)*dx(2)*dx(2)
      else if (ndim == 1) then
        q2i = gas%metric(1, 1, i)*dx(1)*dx(1)
        q2j = gas%metric(1, 1, j)*dx(1)*dx(1)
      else
        q2i = sym_quadratic(ndim, gas%metric(:, :, i), dx)
        q2j = sym_quadratic(ndim, gas%metric(:, :, j), dx)
      end if
      w = 0.5_dp*(gauss_w(q2i, norm_h(i)) + gauss_w(q2j, norm_h(j)))
    case default
      r2 = 0.0_dp
      do d = 1, ndim
        r2 = r2 + dx(d)*dx(d)
      end do
      w = 0.5_dp*(gauss_w(r2*inv_h2(i), norm_h(i)) + gauss_w(r2*inv_h2(j), norm_h(j)))
    end select
  end function flavour_pair_w

  !> The pair kernel's gradient gw = grad_i W_ij (eq. 2.2 / 3.2), antisymmetric in i <-> j,
  !> given dx = x_i - x_j and r2 = |dx|^2; also W_i, W_j at dx and, for ASPH, the squared
  !> eta distances q2i = dx^T M_i dx, q2j (the viscosity's mu uses them).  touching =
  !> .false.: the pair does not interact (the kernels vanish at dx), gw is not set.
  pure subroutine flavour_pair_gradient(kind, ndim, gas, i, j, dx, r2, norm_h, inv_h2, q2i, q2j, wi, wj, gw, &
                                        touching)
    integer, intent(in) :: kind, ndim, i, j
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: dx(max_dim), r2
    real(dp), intent(in), contiguous :: norm_h(:), inv_h2(:)
    real(dp), intent(out) :: q2i, q2j, wi, wj
    real(dp), intent(inout) :: gw(max_dim)
    logical, intent(out) :: touching
    real(dp) :: g
    select case (kind)
    case (HYDRO_ASPH)
      if (ndim == 2) then     ! x^T M x: asph_matrix's sym_quadratic, written out to inline
        q2i = gas%metric(1, 1, i)*dx(1)*dx(1) + 2.0_dp*gas%metric(1, 2, i)*dx(1)*dx(2) + &
              gas%metric(2, 2, i)*dx(2)*dx(2)
        q2j = gas%metric(1, 1, j)*dx(1)*dx(1) + 2.0_dp*gas%metric(1, 2, j)*dx(1)*dx(2) + &
              gas%metric(2, 2, j)*dx(2)*dx(2)
      else if (ndim == 1) then
        q2i = gas%metric(1, 1, i)*dx(1)*dx(1)
        q2j = gas%metric(1, 1, j)*dx(1)*dx(1)
      else
        q2i = sym_quadratic(ndim, gas%metric(:, :, i), dx)
        q2j = sym_quadratic(ndim, gas%metric(:, :, j), dx)
      end if
      wi = gauss_w(q2i, norm_h(i))
      wj = gauss_w(q2j, norm_h(j))
      touching = .not. (wi == 0.0_dp .and. wj == 0.0_dp)
      if (.not. touching) return
      if (ndim == 2) then     ! aniso_pair_gradient written out (the same arithmetic) to inline
        gw(1) = -(wi*(gas%metric(1, 1, i)*dx(1) + gas%metric(1, 2, i)*dx(2)) + &
                  wj*(gas%metric(1, 1, j)*dx(1) + gas%metric(1, 2, j)*dx(2)))
        gw(2) = -(wi*(gas%metric(2, 1, i)*dx(1) + gas%metric(2, 2, i)*dx(2)) + &
                  wj*(gas%metric(2, 1, j)*dx(1) + gas%metric(2, 2, j)*dx(2)))
      else
        call aniso_pair_gradient(ndim, gas%metric(:, :, i), gas%metric(:, :, j), wi, wj, dx, gw)
      end if
    case default
      q2i = 0.0_dp
      q2j = 0.0_dp
      wi = gauss_w(r2*inv_h2(i), norm_h(i))
      wj = gauss_w(r2*inv_h2(j), norm_h(j))
      g = 0.5_dp*(kernel_w_grad_factor(wi, inv_h2(i)) + kernel_w_grad_factor(wj, inv_h2(j)))
      touching = g /= 0.0_dp
      if (touching) gw(1:ndim) = g*dx(1:ndim)
    end select
  end subroutine flavour_pair_gradient

  !> The viscosity's mu_ij without its signal-speed factor (eq. 2.5): SPH
  !> h_ij v.x / (r^2 + eps2 h_ij^2); ASPH in eta space, averaged over the two kernels,
  !> (v.eta_i/(q2i + eps2) + v.eta_j/(q2j + eps2))/2 with eta = G x (eq. 3.2).  dvh: the
  !> total relative velocity (Hubble flow included), vdotx_h = dvh . dx.
  pure real(dp) function flavour_pair_mu(kind, ndim, gas, i, j, dx, dvh, vdotx_h, r2, q2i, q2j, eps2) &
      result(mu_s)
    integer, intent(in) :: kind, ndim, i, j
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: dx(max_dim), dvh(max_dim), vdotx_h, r2, q2i, q2j, eps2
    real(dp) :: eta_i(max_dim), eta_j(max_dim)
    select case (kind)
    case (HYDRO_ASPH)
      call matvec(ndim, gas%gmap(:, :, i), dx, eta_i)
      call matvec(ndim, gas%gmap(:, :, j), dx, eta_j)
      mu_s = 0.5_dp*(dot_product(dvh, eta_i)/(q2i + eps2) + dot_product(dvh, eta_j)/(q2j + eps2))
    case default
      mu_s = 0.5_dp*(gas%h(i) + gas%h(j))*vdotx_h/(r2 + eps2*(0.5_dp*(gas%h(i) + gas%h(j)))**2)
    end select
  end function flavour_pair_mu

  !> grad_i W_ij = (grad W_i + grad W_j)/2 = -(W_i M_i + W_j M_j) x_ij of the ASPH pair kernel
  !> (eq. 3.2; grad W_i = -2 W_i M_i x, §3.1), given W_i and W_j at x_ij.  The force loop's
  !> gradient; asph_api exposes it so that the unit test checks this very routine.
  pure subroutine aniso_pair_gradient(ndim, m_i, m_j, wi, wj, dx, gw)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m_i(ndim, ndim), m_j(ndim, ndim), wi, wj, dx(max_dim)
    real(dp), intent(out) :: gw(max_dim)
    real(dp) :: mx_i(max_dim), mx_j(max_dim)
    call matvec(ndim, m_i, dx, mx_i)
    call matvec(ndim, m_j, dx, mx_j)
    gw = -(wi*mx_i + wj*mx_j)
  end subroutine aniso_pair_gradient

  !> M x for a small matrix, into the first ndim entries of y
  pure subroutine matvec(ndim, m, x, y)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m(ndim, ndim), x(max_dim)
    real(dp), intent(out) :: y(max_dim)
    integer :: a, b
    y = 0.0_dp
    do b = 1, ndim
      do a = 1, ndim
        y(a) = y(a) + m(a, b)*x(b)
      end do
    end do
  end subroutine matvec

  !> The truncated Gaussian at squared eta distance q2 (asph_kernel's kernel_w: C exp(-q2)
  !> inside eta_max, eq. 2.1), given its constant `norm`.
  pure real(dp) function gauss_w(q2, norm) result(w)
    real(dp), intent(in) :: q2, norm
    w = 0.0_dp
    if (q2 < eta_max2) w = norm*exp(-q2)
  end function gauss_w
