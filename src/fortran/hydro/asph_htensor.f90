!> The ASPH smoothing tensor (namelist group `&asph`), PHYSICS.md §3.
!>
!> Convention, used everywhere in the engine: each gas particle carries the kernel metric
!> M_i = G_i^T G_i (symmetric positive definite), so that |eta|^2 = x^T M_i x and the
!> kernel is W_i(x) = C_D sqrt(det M_i) exp(-x^T M_i x) (§3.1).  G_i = M_i^(1/2) is the
!> inverse-length map (eta = G x); H_i = M_i^(-1/2) is the length tensor, whose
!> eigenvalues are the principal smoothing lengths h_k.  Snapshots store H.
!>
!> Evolution (§3.3, metric form): dM/dtau = -(sigma^T M + M sigma); over a step with
!> constant sigma, M <- E^T M E with E = expm(-dt sigma), positive definite for any dt.
!> After each step the volume is tied to the density (prod h_k = h_factor^D m / rho,
!> the D-dimensional analogue of SPH's h rule; in 1D h_x ∝ 1/rho) and the principal
!> lengths are clamped to [h_min, h_max] with an aspect ratio of at most aspect_max (§3.5).
module asph_htensor
  use asph_kinds, only: dp, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_matrix, only: sym_eigen, sym_function, expm
  implicit none
  private
  public :: asph_params_t, read_asph_nml, write_asph_nml, resolve_asph_limits, metric_from_h, &
            derive_shape, evolve_metric, impose_volume_and_limits, ideal_h_blend, length_tensor, &
            max_strain_rate, outside_limits, impose_limits

  type :: asph_params_t
    real(dp) :: aspect_max = 1000.0_dp   !< largest allowed ratio of principal lengths
    real(dp) :: h_min = 0.0_dp           !< smallest principal length (0: 1e-5 of the largest box side)
    real(dp) :: h_max = 0.0_dp           !< largest principal length (0: the smallest box side / 8)
    real(dp) :: tensor_coeff = 0.2_dp    !< C_H of the tensor-change timestep dt <= C_H / |sigma|
    real(dp) :: ideal_h_weight = 0.0_dp  !< omega of the ideal-H relaxation (§3.4); 0: off
    real(dp) :: ideal_h_power = 0.25_dp  !< p of the ideal-H correction X = (D psi)^p
  end type asph_params_t

contains

  subroutine read_asph_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(asph_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: aspect_max, h_min, h_max, tensor_coeff, ideal_h_weight, ideal_h_power
    integer :: ios
    character(len=msg_len) :: iom
    namelist /asph/ aspect_max, h_min, h_max, tensor_coeff, ideal_h_weight, ideal_h_power
    aspect_max = p%aspect_max
    h_min = p%h_min
    h_max = p%h_max
    tensor_coeff = p%tensor_coeff
    ideal_h_weight = p%ideal_h_weight
    ideal_h_power = p%ideal_h_power
    ierr = 0
    rewind(unit)
    read(unit, nml=asph, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &asph: '//trim(iom), ierr)
      return
    end if
    if (.not. (aspect_max >= 1.0_dp) .or. h_min < 0.0_dp .or. h_max < 0.0_dp .or. &
        .not. (tensor_coeff > 0.0_dp) .or. ideal_h_weight < 0.0_dp .or. ideal_h_weight > 1.0_dp .or. &
        .not. (ideal_h_power > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &asph: need aspect_max >= 1, h_min, h_max >= 0, '// &
                       'tensor_coeff > 0, 0 <= ideal_h_weight <= 1, ideal_h_power > 0', ierr)
      return
    end if
    if (h_max > 0.0_dp .and. h_min > h_max) then
      call raise_error(ERR_INPUT, 'scene group &asph: h_min exceeds h_max', ierr)
      return
    end if
    p = asph_params_t(aspect_max, h_min, h_max, tensor_coeff, ideal_h_weight, ideal_h_power)
  end subroutine read_asph_nml

  subroutine write_asph_nml(unit, p)
    integer, intent(in) :: unit
    type(asph_params_t), intent(in) :: p
    real(dp) :: aspect_max, h_min, h_max, tensor_coeff, ideal_h_weight, ideal_h_power
    namelist /asph/ aspect_max, h_min, h_max, tensor_coeff, ideal_h_weight, ideal_h_power
    aspect_max = p%aspect_max
    h_min = p%h_min
    h_max = p%h_max
    tensor_coeff = p%tensor_coeff
    ideal_h_weight = p%ideal_h_weight
    ideal_h_power = p%ideal_h_power
    write(unit, nml=asph)
  end subroutine write_asph_nml

  !> Fill the automatic limits from the box (h_min, h_max given as 0).
  pure subroutine resolve_asph_limits(p, box_sides)
    type(asph_params_t), intent(inout) :: p
    real(dp), intent(in) :: box_sides(:)
    if (p%h_min <= 0.0_dp) p%h_min = 1e-5_dp*maxval(box_sides)
    if (p%h_max <= 0.0_dp) p%h_max = minval(box_sides)/8.0_dp
  end subroutine resolve_asph_limits

  pure function metric_from_h(ndim, h) result(m)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: h
    real(dp) :: m(ndim, ndim)
    integer :: k
    m = 0.0_dp
    do k = 1, ndim
      m(k, k) = 1.0_dp/(h*h)
    end do
  end function metric_from_h

  !> G = M^(1/2), the shortest and longest principal lengths, and their geometric mean.
  pure subroutine derive_shape(ndim, m, g, h_lo, h_hi, h_mean)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m(ndim, ndim)
    real(dp), intent(out) :: g(ndim, ndim), h_lo, h_hi, h_mean
    real(dp) :: lam(ndim), vec(ndim, ndim)
    if (ndim == 1) then           ! 1D: M = 1/h^2
      g(1, 1) = sqrt(m(1, 1))
      h_lo = 1.0_dp/g(1, 1)
      h_hi = h_lo
      h_mean = h_lo
      return
    end if
    call sym_eigen(ndim, m, lam, vec)
    g = sym_function(ndim, vec, sqrt(lam))
    h_lo = 1.0_dp/sqrt(lam(ndim))
    h_hi = 1.0_dp/sqrt(lam(1))
    h_mean = product(lam)**(-0.5_dp/ndim)
  end subroutine derive_shape

  !> H = M^(-1/2), the length tensor (what snapshots store as SmoothingTensor).
  pure function length_tensor(ndim, m) result(h)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: m(ndim, ndim)
    real(dp) :: h(ndim, ndim), lam(ndim), vec(ndim, ndim)
    call sym_eigen(ndim, m, lam, vec)
    h = sym_function(ndim, vec, 1.0_dp/sqrt(lam))
  end function length_tensor

  !> M <- E^T M E, E = expm(-dt sigma): the ellipsoid carried by the flow (eq. 3.3a).
  pure subroutine evolve_metric(ndim, dt, sigma, m)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: dt, sigma(ndim, ndim)
    real(dp), intent(inout) :: m(ndim, ndim)
    real(dp) :: e(ndim, ndim)
    if (ndim == 1) then           ! 1D: h_x grows as exp(dt dv/dx)
      m(1, 1) = m(1, 1)*exp(-2.0_dp*dt*sigma(1, 1))
      return
    end if
    if (ndim == 2) then           ! fixed-size arrays: the same products without temporaries
      call evolve_metric_2(dt, sigma, m)
      return
    end if
    e = expm(ndim, -dt*sigma)
    m = matmul(transpose(e), matmul(m, e))
    m = 0.5_dp*(m + transpose(m))
  end subroutine evolve_metric

  pure subroutine evolve_metric_2(dt, sigma, m)
    real(dp), intent(in) :: dt, sigma(2, 2)
    real(dp), intent(inout) :: m(2, 2)
    real(dp) :: e(2, 2)
    e = expm(2, -dt*sigma)
    m = matmul(transpose(e), matmul(m, e))
    m = 0.5_dp*(m + transpose(m))
  end subroutine evolve_metric_2

  !> Scale M so that prod h_k = h_factor^D m / rho, then clamp the principal lengths;
  !> also returns the derived shape (as derive_shape) from the same decomposition.
  pure subroutine impose_volume_and_limits(p, ndim, h_factor, mass, rho, m, g, h_lo, h_hi, h_mean)
    type(asph_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    real(dp), intent(in) :: h_factor, mass, rho
    real(dp), intent(inout) :: m(ndim, ndim)
    real(dp), intent(out) :: g(ndim, ndim), h_lo, h_hi, h_mean
    real(dp) :: lam(ndim), vec(ndim, ndim), h(ndim), target_volume, volume
    if (ndim == 1) then           ! 1D: h_x = h_factor m / rho (Paper I's h_x ∝ 1/rho)
      h(1) = min(max(h_factor*mass/rho, p%h_min), p%h_max)
      m(1, 1) = 1.0_dp/(h(1)*h(1))
      g(1, 1) = 1.0_dp/h(1)
      h_lo = h(1)
      h_hi = h(1)
      h_mean = h(1)
      return
    end if
    call sym_eigen(ndim, m, lam, vec)
    h = 1.0_dp/sqrt(lam)
    target_volume = h_factor**ndim*mass/rho
    volume = product(h)
    h = h*(target_volume/volume)**(1.0_dp/ndim)
    call clamp_lengths(p, h)
    m = sym_function(ndim, vec, 1.0_dp/(h*h))
    g = sym_function(ndim, vec, 1.0_dp/h)
    h_lo = minval(h)
    h_hi = maxval(h)
    h_mean = product(h)**(1.0_dp/ndim)
  end subroutine impose_volume_and_limits

  !> The limits of §3.5 on principal lengths h: each within [h_min, h_max], then none
  !> shorter than the longest / aspect_max (so the ratio is at most aspect_max).
  pure subroutine clamp_lengths(p, h)
    type(asph_params_t), intent(in) :: p
    real(dp), intent(inout) :: h(:)
    h = min(max(h, p%h_min), p%h_max)
    h = max(h, maxval(h)/p%aspect_max)
  end subroutine clamp_lengths

  !> Whether a shape (its shortest and longest principal lengths) breaks the limits of §3.5.
  !> The tensor carried by the flow between density evaluations (M <- E^T M E) can: with
  !> time bins an inactive particle is carried over many ticks before its next update.
  pure logical function outside_limits(p, h_lo, h_hi)
    type(asph_params_t), intent(in) :: p
    real(dp), intent(in) :: h_lo, h_hi
    outside_limits = h_lo < p%h_min .or. h_hi > p%h_max .or. h_hi > p%aspect_max*h_lo
  end function outside_limits

  !> The limits of §3.5 imposed on M without tying its volume to a density (for a carried
  !> tensor that left them); also returns the derived shape, as derive_shape.
  pure subroutine impose_limits(p, ndim, m, g, h_lo, h_hi, h_mean)
    type(asph_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    real(dp), intent(inout) :: m(ndim, ndim)
    real(dp), intent(out) :: g(ndim, ndim), h_lo, h_hi, h_mean
    real(dp) :: lam(ndim), vec(ndim, ndim), h(ndim)
    if (ndim == 1) then
      h(1) = 1.0_dp/sqrt(m(1, 1))
      call clamp_lengths(p, h)
      m(1, 1) = 1.0_dp/(h(1)*h(1))
      g(1, 1) = 1.0_dp/h(1)
    else
      call sym_eigen(ndim, m, lam, vec)
      h = 1.0_dp/sqrt(lam)
      call clamp_lengths(p, h)
      m = sym_function(ndim, vec, 1.0_dp/(h*h))
      g = sym_function(ndim, vec, 1.0_dp/h)
    end if
    h_lo = minval(h)
    h_hi = maxval(h)
    h_mean = product(h)**(1.0_dp/ndim)
  end subroutine impose_limits

  !> The ideal-H nudge of §3.4: psi is the W-weighted second moment of the neighbour
  !> directions in eta space; T = X/det(X)^(1/D), X = (D psi)^p; M_ideal = G T^2 G;
  !> log M <- (1 - omega) log M + omega log M_ideal.  The caller re-imposes the volume.
  pure subroutine ideal_h_blend(p, ndim, psi, m)
    type(asph_params_t), intent(in) :: p
    integer, intent(in) :: ndim
    real(dp), intent(in) :: psi(ndim, ndim)
    real(dp), intent(inout) :: m(ndim, ndim)
    real(dp) :: lam(ndim), vec(ndim, ndim), g(ndim, ndim), t2(ndim, ndim), mi(ndim, ndim)
    real(dp) :: lm(ndim), vm(ndim, ndim), li(ndim), vi(ndim, ndim), logm(ndim, ndim)
    real(dp) :: xl(ndim)
    if (p%ideal_h_weight <= 0.0_dp .or. ndim == 1) return
    call sym_eigen(ndim, psi, lam, vec)
    if (minval(lam) <= 0.0_dp) return          ! too few neighbours to say anything
    xl = (ndim*lam)**p%ideal_h_power
    xl = xl/product(xl)**(1.0_dp/ndim)
    t2 = sym_function(ndim, vec, xl*xl)
    call sym_eigen(ndim, m, lm, vm)
    g = sym_function(ndim, vm, sqrt(lm))
    mi = matmul(g, matmul(t2, g))
    mi = 0.5_dp*(mi + transpose(mi))
    call sym_eigen(ndim, mi, li, vi)
    logm = (1.0_dp - p%ideal_h_weight)*sym_function(ndim, vm, log(lm)) + &
           p%ideal_h_weight*sym_function(ndim, vi, log(li))
    call sym_eigen(ndim, 0.5_dp*(logm + transpose(logm)), lam, vec)
    m = sym_function(ndim, vec, exp(lam))
  end subroutine ideal_h_blend

  !> Largest |eigenvalue| of the symmetric part of sigma (the tensor-change timestep).
  pure real(dp) function max_strain_rate(ndim, sigma) result(rate)
    integer, intent(in) :: ndim
    real(dp), intent(in) :: sigma(ndim, ndim)
    real(dp) :: lam(ndim), vec(ndim, ndim)
    if (ndim == 1) then
      rate = abs(sigma(1, 1))
      return
    end if
    call sym_eigen(ndim, 0.5_dp*(sigma + transpose(sigma)), lam, vec)
    rate = maxval(abs(lam))
  end function max_strain_rate
end module asph_htensor
