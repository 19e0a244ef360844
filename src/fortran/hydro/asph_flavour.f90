!> The hydro flavour: everything in which standard SPH (a scalar h, PHYSICS.md §2) and ASPH
!> (the metric M = G^T G of an ellipsoidal kernel, §3) differ, behind one interface that the
!> integrator and the pair loops of asph_hydro call without knowing which flavour runs
!> (as SWIFT's hydro/<flavour> headers or Spheral's physics packages).  Every procedure
!> takes the flavour `kind` (physics_t%hydro_kind, HYDRO_SPH or HYDRO_ASPH) and selects on
!> it here; a new flavour is a new case in each of them (docs/DESIGN.md, "Hydro flavours").
!>
!> Per run:       flavour_check_limits, flavour_start, flavour_clamps, flavour_needs_gradient
!> Per step:      flavour_predict_smoothing (h or M carried by the flow over dt),
!>                flavour_update_smoothing (h or the tensor's volume from the summed density),
!>                flavour_timestep (the length the criteria use and the flavour's own limit)
!> Neighbours:    flavour_support (each kernel's longest axis), flavour_pairs_complete,
!>                flavour_build_pairs
!> Pair geometry: flavour_kernel_constants here; the per-pair procedures flavour_pair_w,
!>                flavour_pair_gradient, flavour_pair_mu (the pair loops' kernel, its
!>                gradient and the viscous mu) in asph_flavour_pairs.inc, which asph_hydro
!>                includes so that the compiler inlines them into its loops (gfortran
!>                inlines nothing across modules without LTO)
module asph_flavour
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_physics, only: HYDRO_ASPH
  use asph_box, only: box_t, box_volume
  use asph_particles, only: gas_t
  use asph_kernel, only: kernel_norm
  use asph_matrix, only: determinant
  use asph_smoothing, only: smoothing_params_t, h_from_density, predict_h
  use asph_htensor, only: asph_params_t, resolve_asph_limits, metric_from_h, derive_shape, evolve_metric, &
                          outside_limits, impose_limits, &
                          impose_volume_and_limits, ideal_h_blend, max_strain_rate
  use asph_neighbours, only: neighbour_params_t, pairs_t, build_pairs, pairs_still_complete, rebuild_rows
  implicit none
  private
  public :: flavour_check_limits, flavour_start, flavour_clamps, flavour_needs_gradient, &
            flavour_predict_smoothing, flavour_update_smoothing, flavour_timestep, flavour_support, &
            flavour_pairs_complete, flavour_build_pairs, flavour_kernel_constants, flavour_shortest, &
            flavour_rebuild_rows

contains

  ! ============================================================ per run

  !> The smoothing-length limits, once, before any step (input errors).  ASPH: h_min and
  !> h_max resolved from the box (0: automatic), h_min below h_max, and both on the right
  !> side of the smoothing length at the mean density, h_factor (V/N)^(1/D), or every kernel
  !> would be pinned at a limit (§3.5).  SPH has no limits.
  subroutine flavour_check_limits(kind, box, sm, ap, n_total, ierr)
    integer, intent(in) :: kind
    type(box_t), intent(in) :: box
    type(smoothing_params_t), intent(in) :: sm
    type(asph_params_t), intent(inout) :: ap
    integer, intent(in) :: n_total
    integer, intent(out) :: ierr
    real(dp) :: h_mean
    character(len=msg_len) :: text
    ierr = 0
    if (kind /= HYDRO_ASPH) return
    call resolve_asph_limits(ap, box%size(1:box%ndim))
    if (ap%h_min > ap%h_max) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', ap%h_min, &
        ' exceeds h_max = ', ap%h_max, ' (h_max = 0: the smallest box side / 8)'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    h_mean = sm%h_factor*(box_volume(box)/max(1, n_total))**(1.0_dp/box%ndim)
    if (ap%h_max < h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_max = ', ap%h_max, &
        ' is below the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_max'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    if (ap%h_min > h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', ap%h_min, &
        ' exceeds the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_min'
      call raise_error(ERR_INPUT, trim(text), ierr)
    end if
  end subroutine flavour_check_limits

  !> The smoothing state of the loaded particles.  ASPH: with no tensors given (`fresh`) the
  !> kernels start isotropic, M = 1/h^2 (§3.3), and G, h_lo, h_hi, h follow from M.
  subroutine flavour_start(kind, ndim, fresh, gas)
    integer, intent(in) :: kind, ndim
    logical, intent(in) :: fresh
    type(gas_t), intent(inout) :: gas
    integer :: i
    if (kind /= HYDRO_ASPH) return
    if (fresh) then
      do i = 1, gas%n
        gas%metric(:, :, i) = metric_from_h(ndim, gas%h(i))
      end do
    end if
    do i = 1, gas%n
      call derive_shape(ndim, gas%metric(:, :, i), gas%gmap(:, :, i), gas%h_lo(i), gas%h_hi(i), gas%h(i))
    end do
  end subroutine flavour_start

  !> The flavour clamps its principal lengths to [h_min, h_max] (ASPH, §3.5): the run then
  !> checks that most of the gas is not pinned at a limit (asph_checks' check_clamps).
  logical pure function flavour_clamps(kind)
    integer, intent(in) :: kind
    flavour_clamps = kind == HYDRO_ASPH
  end function flavour_clamps

  !> The flavour needs the velocity gradient sigma (ASPH: the tensor's evolution, eq. 3.3).
  logical pure function flavour_needs_gradient(kind)
    integer, intent(in) :: kind
    flavour_needs_gradient = kind == HYDRO_ASPH
  end function flavour_needs_gradient

  ! ============================================================ per step

  !> The smoothing carried by the flow over dt between density evaluations: SPH
  !> h <- h exp(dt div v / D') (§2.4); ASPH M <- E^T M E with the last velocity gradient
  !> (eq. 3.3) and the derived shape, held within the limits of §3.5 (a tensor carried
  !> over many ticks of the time bins can leave them before its particle's next update;
  !> within them nothing changes).
  subroutine flavour_predict_smoothing(kind, ndim, sm, ap, dt, gas)
    integer, intent(in) :: kind, ndim
    type(smoothing_params_t), intent(in) :: sm
    type(asph_params_t), intent(in) :: ap
    real(dp), intent(in) :: dt
    type(gas_t), intent(inout) :: gas
    integer :: i, n
    n = gas%n
    select case (kind)
    case (HYDRO_ASPH)
      do i = 1, n
        call evolve_metric(ndim, dt, gas%sigma(:, :, i), gas%metric(:, :, i))
        call derive_shape(ndim, gas%metric(:, :, i), gas%gmap(:, :, i), gas%h_lo(i), gas%h_hi(i), gas%h(i))
        if (outside_limits(ap, gas%h_lo(i), gas%h_hi(i))) &
          call impose_limits(ap, ndim, gas%metric(:, :, i), gas%gmap(:, :, i), gas%h_lo(i), gas%h_hi(i), gas%h(i))
      end do
    case default
      call predict_h(sm, ndim, dt, gas%divv(1:n), gas%h(1:n))
    end select
  end subroutine flavour_predict_smoothing

  !> After a density sum: SPH h from the density rule (eq. 2.4); ASPH the tensor's volume
  !> from the density (and the optional ideal-H nudge, §3.4), the limits (§3.5) and the
  !> derived shape.  With `active` (time bins) only the active particles; the others keep
  !> the carried h or tensor.
  subroutine flavour_update_smoothing(kind, ndim, sm, ap, rho_bar, gas, active)
    integer, intent(in) :: kind, ndim
    type(smoothing_params_t), intent(in) :: sm
    type(asph_params_t), intent(in) :: ap
    real(dp), intent(in) :: rho_bar
    type(gas_t), intent(inout) :: gas
    logical, intent(in), optional :: active(:)
    integer :: i, n
    real(dp), allocatable :: h_new(:)
    n = gas%n
    select case (kind)
    case (HYDRO_ASPH)
      do i = 1, n
        if (present(active)) then
          if (.not. active(i)) cycle
        end if
        if (allocated(gas%psi)) call ideal_h_blend(ap, ndim, gas%psi(:, :, i), gas%metric(:, :, i))
        call impose_volume_and_limits(ap, ndim, sm%h_factor, gas%m(i), gas%rho(i), gas%metric(:, :, i), &
                                      gas%gmap(:, :, i), gas%h_lo(i), gas%h_hi(i), gas%h(i))
      end do
    case default
      if (present(active)) then
        h_new = gas%h(1:n)
        call h_from_density(sm, ndim, gas%m(1:n), gas%rho(1:n), rho_bar, h_new)
        where (active(1:n)) gas%h(1:n) = h_new
        return
      end if
      call h_from_density(sm, ndim, gas%m(1:n), gas%rho(1:n), rho_bar, gas%h(1:n))
    end select
  end subroutine flavour_update_smoothing

  !> The flavour's part of particle i's timestep (§1.5): `h`, the length the Courant,
  !> force and wall criteria use (SPH h; ASPH the shortest axis h_lo), and `dt_own`, the
  !> flavour's own limit (ASPH: the tensor-change step C_H / |sigma|, no axis changing by
  !> more than ~C_H per step; huge when there is none).
  subroutine flavour_timestep(kind, ndim, ap, gas, i, h, dt_own)
    integer, intent(in) :: kind, ndim
    type(asph_params_t), intent(in) :: ap
    type(gas_t), intent(in) :: gas
    integer, intent(in) :: i
    real(dp), intent(out) :: h, dt_own
    real(dp) :: rate
    dt_own = huge(1.0_dp)
    select case (kind)
    case (HYDRO_ASPH)
      h = gas%h_lo(i)
      rate = max_strain_rate(ndim, gas%sigma(:, :, i))
      if (rate > 0.0_dp) dt_own = ap%tensor_coeff/rate
    case default
      h = gas%h(i)
    end select
  end subroutine flavour_timestep

  ! ============================================================ neighbours

  !> Each kernel's longest axis (SPH h, ASPH h_hi), own particles and halo copies: the
  !> support radius is eta_max times it (the halo, the time bins' limiter).
  function flavour_support(kind, gas) result(h)
    integer, intent(in) :: kind
    type(gas_t), intent(in) :: gas
    real(dp), allocatable :: h(:)
    select case (kind)
    case (HYDRO_ASPH)
      h = gas%h_hi
    case default
      h = gas%h
    end select
  end function flavour_support

  !> The pair list still holds every pair within the kernels' reach eta_cut: spheres of
  !> radius eta_cut h (SPH), or either ellipsoid |G x| < eta_cut (ASPH) (asph_neighbours).
  !> `key`, `active`: pairs_still_complete's (time bins: only the particles the active ones'
  !> pairs need are tested, and a second test at the same positions retests the active ones).
  logical function flavour_pairs_complete(kind, box, p, gas, eta_cut, pairs, d2max, local, fail, key, active) &
      result(ok)
    integer, intent(in) :: kind
    type(box_t), intent(in) :: box
    type(neighbour_params_t), intent(in) :: p
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: eta_cut, d2max
    type(pairs_t), intent(inout) :: pairs
    logical, intent(in) :: local
    logical, allocatable, intent(inout), optional :: fail(:)   !< per particle (time bins, one rank)
    integer(i8), intent(in), optional :: key
    logical, intent(in), optional :: active(:)
    select case (kind)
    case (HYDRO_ASPH)
      ok = pairs_still_complete(box, p, gas%x, eta_cut*gas%h_hi, pairs, d2max, gas%gmap, gas%h_lo, local=local, &
                                fail=fail, key=key, active=active)
    case default
      ok = pairs_still_complete(box, p, gas%x, eta_cut*gas%h, pairs, d2max, local=local, fail=fail, key=key, &
                                active=active)
    end select
  end function flavour_pairs_complete

  !> List the pairs within the kernels' reach eta_cut (spheres of radius eta_cut h, or the
  !> ellipsoids |G x| < eta_cut inside their bounding spheres eta_cut h_hi).  Collective
  !> only through the caller's agreement on ierr.
  subroutine flavour_build_pairs(kind, box, gas, eta_cut, pairs, ierr)
    integer, intent(in) :: kind
    type(box_t), intent(in) :: box
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: eta_cut
    type(pairs_t), intent(inout) :: pairs
    integer, intent(out) :: ierr
    select case (kind)
    case (HYDRO_ASPH)
      call build_pairs(box, gas%x, eta_cut*gas%h_hi, 1, size(gas%m), pairs, ierr, gas%metric, eta_cut, gas%n)
    case default
      call build_pairs(box, gas%x, eta_cut*gas%h, 1, size(gas%m), pairs, ierr, n_owned=gas%n)
    end select
  end subroutine flavour_build_pairs

  !> The kernel's shortest length: h (SPH) or the shortest principal axis h_lo (ASPH); the
  !> skin margin of a re-searched particle is measured in it.
  function flavour_shortest(kind, gas) result(h)
    integer, intent(in) :: kind
    type(gas_t), intent(in) :: gas
    real(dp), allocatable :: h(:)
    select case (kind)
    case (HYDRO_ASPH)
      h = gas%h_lo
    case default
      h = gas%h
    end select
  end function flavour_shortest

  !> Re-search the pairs of the particles that `fail` the completeness test (time bins, one
  !> rank: asph_neighbours' rebuild_rows), each within eta_cut of its own kernel.
  subroutine flavour_rebuild_rows(kind, box, gas, eta_cut, pairs, fail, shift, done)
    integer, intent(in) :: kind
    type(box_t), intent(in) :: box
    type(gas_t), intent(in) :: gas
    real(dp), intent(in) :: eta_cut, shift(:, :)
    type(pairs_t), intent(inout) :: pairs
    logical, intent(in) :: fail(:)
    logical, intent(out) :: done
    select case (kind)
    case (HYDRO_ASPH)
      call rebuild_rows(box, gas%x, eta_cut*gas%h_hi, pairs, fail, shift, done, gas%metric, eta_cut)
    case default
      call rebuild_rows(box, gas%x, eta_cut*gas%h, pairs, fail, shift, done)
    end select
  end subroutine flavour_rebuild_rows

  ! ============================================================ pair geometry

  !> Per particle (own and halo copies): SPH C_D/h^D and 1/h^2; ASPH C_D sqrt(det M)
  !> (inv_h2 = 1, unused), the constants of W_i (§2.1, §3.1).
  subroutine flavour_kernel_constants(kind, ndim, gas, norm_h, inv_h2)
    integer, intent(in) :: kind, ndim
    type(gas_t), intent(in) :: gas
    real(dp), allocatable, intent(out) :: norm_h(:), inv_h2(:)
    integer :: i
    real(dp) :: cnorm
    cnorm = kernel_norm(ndim)
    allocate(norm_h(size(gas%m)), inv_h2(size(gas%m)))
    select case (kind)
    case (HYDRO_ASPH)
      do i = 1, size(gas%m)
        norm_h(i) = cnorm*sqrt(determinant(ndim, gas%metric(:, :, i)))
      end do
      inv_h2 = 1.0_dp
    case default
      norm_h = cnorm/gas%h**ndim
      inv_h2 = 1.0_dp/gas%h**2
    end select
  end subroutine flavour_kernel_constants

end module asph_flavour
