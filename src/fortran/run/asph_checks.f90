!> The always-on checks of the state after each step: cheap O(N) scans that fail loudly,
!> naming the step, the particle (by index and id) and the quantity.  Each rank checks its
!> own particles; the integrator makes every rank agree on the first failure
!> (agree_on_error, which names the rank).
module asph_checks
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_STATE, ERR_INPUT, raise_error, error_facts_t, set_error_facts
  use asph_state, only: state_t
  use asph_kernel, only: kernel_norm
  use asph_warnings, only: warn
  use asph_box, only: min_image
  use asph_kernel, only: kernel_w
  use asph_matrix, only: sym_eigen
  use asph_domain, only: sum_across, minloc_across
  implicit none
  private
  public :: check_gas, check_dm, check_neighbours, check_clamps, is_pinned, step_context, state_error
  public :: check_pace, reset_pace, check_dt_floor, check_sampling

  !> A particle whose own kernel centre gives more than this share of its summed density
  !> has, in effect, no neighbours (on a lattice at the default h_factor = 1.2 the share is
  !> 0.47 in 1D, 0.22 in 2D, 0.10 in 3D: C_D / h_factor^D).
  real(dp), parameter :: isolated_self_share = 0.9_dp
  !> More than this fraction of the gas with a principal length at h_min or h_max: the
  !> clamps, not the density, set the kernels (the answer is the clamp's, not the physics').
  real(dp), parameter :: pinned_fraction_max = 0.5_dp
  !> More than this fraction at a clamp (but not more than pinned_fraction_max): a warning.
  real(dp), parameter :: pinned_fraction_warn = 0.1_dp

  !> The sampling check (SPH in 2D/3D): a particle whose kernel's second moment over its
  !> neighbours, along its worst axis, is below this fraction of the continuum's h^2/2 spans
  !> too few particles across that axis (on a lattice compressed 4x along x: 0.55 at
  !> h_factor 1.2, h/Delta_y = 0.58, which is unstable; 0.95 at 1.6; 0.99 at 2.0 and on an
  !> isotropic lattice at the h_factor floor 0.9; docs/stability.md).
  real(dp), parameter :: sampling_min = 0.8_dp
  !> More than this fraction of the gas under-sampled: a warning.
  real(dp), parameter :: sampled_fraction_warn = 0.1_dp
  !> The sampling check runs every this many steps (it is a pair loop of its own).
  integer, parameter :: sampling_every = 10

  !> The pace check: the steps to the run's end projected from the last pace_window steps,
  !> against what the first pace_window steps projected.
  integer, parameter :: pace_window = 16
  !> Projections below this many steps never warn (a short run's pace is not a concern).
  real(dp), parameter :: pace_min_steps = 1000.0_dp

  !> The pace record of the run (one run per process, like asph_errors' error record; the
  !> same on every rank: it sees only the global clock).  reset_pace starts a new one.
  type :: pace_t
    logical :: started = .false.
    integer(i8) :: step0 = 0              !< the step at which the record started
    integer(i8) :: last_step = -1         !< the last step seen
    real(dp) :: predicted = 0.0_dp        !< steps to the end the first window projected (0: not yet)
    real(dp) :: w_hist(0:pace_window - 1) = 0.0_dp   !< w at the last pace_window steps (a ring)
  end type pace_t
  type(pace_t) :: pace

contains

  !> Gas: finite positions inside the box and velocities, positive masses, energies and
  !> smoothing lengths; after a step also positive densities and (ASPH) tensors that are
  !> positive definite within aspect_max.  `initial`: checking initial conditions (before
  !> any density exists); initial conditions that fail are an input error (exit code 2),
  !> a failing step a state error.
  subroutine check_gas(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    ierr = 0
    if (.not. allocated(s%gas%m)) return     ! no gas in this run
    call check_motion(s, 'gas', s%gas%x(:, 1:s%gas%n), s%gas%v(:, 1:s%gas%n), s%gas%m(1:s%gas%n), &
                      s%gas%id(1:s%gas%n), initial, i, ierr)
    if (ierr /= 0) return
    do i = 1, s%gas%n
      if (.not. ieee_is_finite(s%gas%u(i))) then
        call report(s, 'gas', i, s%gas%id(i), 'internal energy', s%gas%u(i), 'is not finite', initial, ierr)
        return
      end if
      if (.not. (s%gas%u(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'internal energy', s%gas%u(i), 'is not positive', initial, ierr)
        return
      end if
      if (.not. ieee_is_finite(s%gas%h(i)) .or. .not. (s%gas%h(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'smoothing length', s%gas%h(i), 'is not positive and finite', &
                    initial, ierr)
        return
      end if
      if (initial) cycle
      if (.not. ieee_is_finite(s%gas%rho(i)) .or. .not. (s%gas%rho(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'density', s%gas%rho(i), 'is not positive and finite', initial, ierr)
        return
      end if
      if (allocated(s%gas%h_lo)) then      ! ASPH: H positive definite, aspect within its limit
        if (.not. ieee_is_finite(s%gas%h_lo(i)) .or. .not. (s%gas%h_lo(i) > 0.0_dp) .or. &
            .not. ieee_is_finite(s%gas%h_hi(i))) then
          call report(s, 'gas', i, s%gas%id(i), 'shortest smoothing axis', s%gas%h_lo(i), &
                      'is not positive and finite (H not positive definite)', initial, ierr)
          return
        end if
        if (s%gas%h_hi(i) > s%cfg%asph%aspect_max*s%gas%h_lo(i)*(1.0_dp + 1e-9_dp)) then
          call report(s, 'gas', i, s%gas%id(i), 'smoothing tensor aspect ratio', s%gas%h_hi(i)/s%gas%h_lo(i), &
                      'exceeds aspect_max', initial, ierr)
          return
        end if
      end if
    end do
  end subroutine check_gas

  !> Dark matter: finite positions inside the box and velocities, positive masses.
  subroutine check_dm(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    ierr = 0
    if (.not. allocated(s%dm%m)) return      ! no dark matter in this run
    call check_motion(s, 'dark-matter', s%dm%x, s%dm%v, s%dm%m, s%dm%id, initial, i, ierr)
  end subroutine check_dm

  !> What every particle must satisfy; `bad` is the first offender.
  subroutine check_motion(s, kind, x, v, m, id, initial, bad, ierr)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind
    real(dp), intent(in) :: x(:, :), v(:, :), m(:)
    integer(i8), intent(in) :: id(:)
    logical, intent(in) :: initial
    integer, intent(out) :: bad, ierr
    integer :: i, d
    ierr = 0
    bad = 0
    do i = 1, size(m)
      bad = i
      do d = 1, s%cfg%ndim
        if (.not. ieee_is_finite(x(d, i))) then
          call report(s, kind, i, id(i), 'position', x(d, i), 'is not finite', initial, ierr)
          return
        end if
        if (.not. ieee_is_finite(v(d, i))) then
          call report(s, kind, i, id(i), 'velocity', v(d, i), 'is not finite', initial, ierr)
          return
        end if
        if (x(d, i) < 0.0_dp .or. x(d, i) > s%cfg%box%size(d)) then
          call report(s, kind, i, id(i), 'position', x(d, i), 'lies outside the box', initial, ierr)
          return
        end if
      end do
      if (.not. ieee_is_finite(m(i)) .or. .not. (m(i) > 0.0_dp)) then
        call report(s, kind, i, id(i), 'mass', m(i), 'is not positive and finite', initial, ierr)
        return
      end if
    end do
    bad = 0
  end subroutine check_motion

  !> One line: where (initial conditions, or the step and time), which particle, what.
  !> `during`: inside a step (its number is s%step + 1), else after it.
  subroutine report(s, kind, i, id, quantity, value, what, initial, ierr, during)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind, quantity, what
    integer, intent(in) :: i
    integer(i8), intent(in) :: id
    real(dp), intent(in) :: value
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    logical, intent(in), optional :: during
    character(len=msg_len) :: text
    integer(i8) :: place
    logical :: inside
    inside = .false.
    if (present(during)) inside = during
    place = i                      ! the particle's place in the loaded set (1-based)
    if (kind == 'gas' .and. allocated(s%gas%seq)) place = s%gas%seq(i)
    if (kind /= 'gas' .and. allocated(s%dm%seq)) place = s%dm%seq(i)
    if (initial) then
      write(text, '(a,i0,a,i0,a,es12.4e3,1x,a)') 'initial conditions: '//kind//' particle ', place, ' (id ', id, &
        '): '//quantity//' = ', value, what
      call raise_error(ERR_INPUT, trim(text), ierr)
    else
      write(text, '(a,i0,a,i0,a,es12.4e3,1x,a)') step_context(s, inside)//': '//kind// &
        ' particle ', place, ' (id ', id, '): '//quantity//' = ', value, what
      call state_error(s, trim(text), id, quantity, ierr, inside)
    end if
  end subroutine report

  !> 'step N (t = ..., dt = ... limited by <criterion> at particle id K)': where a state
  !> error happened and what set the step that led to it.
  function step_context(s, during) result(text)
    type(state_t), intent(in) :: s
    logical, intent(in) :: during        !< inside a step (number s%step + 1) rather than after
    character(len=:), allocatable :: text
    character(len=msg_len) :: buf
    write(buf, '(a,i0,a,es12.5e3,a,es11.4e3)') 'step ', s%step + merge(1, 0, during), ' (t = ', s%t, &
      ', dt = ', s%dt_try
    text = trim(buf)
    if (len_trim(s%dt_criterion) > 0) then
      write(buf, '(a,i0)') ' limited by the '//trim(s%dt_criterion)//' criterion of particle id ', s%dt_particle
      if (s%dt_particle < 0) buf = ' limited by the '//trim(s%dt_criterion)
      text = text//trim(buf)
    end if
    text = text//')'
  end function step_context

  !> Raise a state error (exit code 3) with its facts: the step, the particle, dt, what
  !> limited dt, the quantity.  Before the first step (initial conditions) it is an input
  !> error (exit code 2).
  subroutine state_error(s, text, id, quantity, ierr, during)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: text, quantity
    integer(i8), intent(in) :: id
    integer, intent(out) :: ierr
    logical, intent(in) :: during
    call raise_error(ERR_STATE, text, ierr)
    call set_error_facts(error_facts_t(s%step + merge(1, 0, during), id, s%dt_try, s%dt_criterion, quantity))
  end subroutine state_error

  !> After a density sum, before h follows from it: a particle whose own kernel centre
  !> makes up more than isolated_self_share of its density has too few neighbours for its
  !> kernel (an isolated particle, or h collapsing toward 0).  The self term is
  !> m C_D / h^D (ASPH: C_D sqrt(det M) = C_D / h_mean^D), PHYSICS.md §2.1.  Only where h
  !> follows the spacing: not with h_rule = 'pseudo3d' (h ∝ rho^(-1/3) in 1D spans ever
  !> fewer neighbours in voids, by design: Paper I's 1D SPH), nor for an ASPH kernel held
  !> at h_min or h_max (check_clamps counts those).
  subroutine check_neighbours(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i, n, nd
    real(dp) :: share, cnorm
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%smoothing%h_rule == 'pseudo3d') return
    n = s%gas%n
    nd = s%cfg%ndim
    cnorm = kernel_norm(nd)
    do i = 1, n
      share = s%gas%m(i)*cnorm/(s%gas%h(i)**nd*s%gas%rho(i))
      if (share > isolated_self_share) then
        if (.not. allocated(s%gas%h_lo)) exit
        if (.not. is_pinned(s, i)) exit
      end if
    end do
    if (i > n) return
    write(text, '(a,f6.3,a,f4.2,a,es11.4e3,a)') 'is too small: its own kernel centre gives ', share, &
      ' of its density (more than ', isolated_self_share, ' means no neighbours within its kernel, h = ', &
      s%gas%h(i), '): too few particles for the kernel (raise h_factor or the particle number)'
    call report(s, 'gas', i, s%gas%id(i), 'neighbour share of density', 1.0_dp - share, trim(text), &
                initial, ierr, .true.)
  end subroutine check_neighbours

  !> ASPH, after the principal lengths were clamped to [h_min, h_max]: if more than
  !> pinned_fraction_max of the gas (on all ranks: n_pinned_all of n_all) sits at a clamp
  !> the clamps set the answer; name one such particle.
  subroutine check_clamps(s, n_pinned_all, initial, ierr)
    type(state_t), intent(in) :: s
    integer, intent(in) :: n_pinned_all
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    character(len=msg_len) :: text
    ierr = 0
    if (real(n_pinned_all, dp) <= pinned_fraction_max*real(max(1, s%n_gas_total), dp)) then
      if (real(n_pinned_all, dp) > pinned_fraction_warn*real(max(1, s%n_gas_total), dp) .and. .not. initial) then
        write(text, '(a,i0,a,i0,a,es11.4e3,a,es11.4e3,a)') ': ', n_pinned_all, ' of ', s%n_gas_total, &
          ' gas particles have a principal length at a clamp (&asph h_min = ', s%cfg%asph%h_min, ', h_max = ', &
          s%cfg%asph%h_max, '): there the clamps, not the density, set the kernels'
        call warn('kernels at a clamp', s%step + 1, step_context(s, .true.)//trim(text))   ! inside a step
      end if
      return
    end if
    do i = 1, s%gas%n
      if (is_pinned(s, i)) exit
    end do
    if (i > s%gas%n) then             ! the pinned particles live on other ranks
      i = 1
    end if
    write(text, '(a,i0,a,i0,a,es11.4e3,a,es11.4e3,a)') 'sits at a clamp, as do ', n_pinned_all, ' of ', &
      s%n_gas_total, ' gas particles (&asph h_min = ', s%cfg%asph%h_min, ', h_max = ', s%cfg%asph%h_max, &
      '): the clamps, not the density, set the kernels (widen the limits or change h_factor)'
    call report(s, 'gas', i, s%gas%id(i), 'shortest smoothing axis', s%gas%h_lo(i), trim(text), initial, ierr, &
                .true.)
  end subroutine check_clamps


  !> The run's pace, before each step (both integrators; collective quantities only, so it
  !> needs no communication): w is the integration variable now (t, or tau), w_end its value
  !> at the run's end (&time t_end).  Projected from the last pace_window steps, the run
  !> needs P = (steps so far) + (w_end - w)/(mean step of the window) steps; P0 is that
  !> projection after the first window.  Warns (asph_warnings) when P exceeds &time
  !> slow_factor x P0 (a run far slower than its own start predicted: a timestep that keeps
  !> shrinking) and when the steps taken plus those projected exceed &time max_steps (a
  !> run that will stop on its budget: better said now than hours later).
  subroutine check_pace(s, w, w_end)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: w, w_end
    integer(i8) :: k
    real(dp) :: old, mean_dt, projected, remaining
    character(len=msg_len) :: text
    if (.not. pace%started .or. s%step < pace%last_step) then
      pace = pace_t(started=.true., step0=s%step, last_step=s%step - 1)
    end if
    if (s%step == pace%last_step) return          ! seen (a new evolve call at the same step)
    pace%last_step = s%step
    k = s%step - pace%step0
    old = pace%w_hist(mod(k, int(pace_window, i8)))     ! w at step k - pace_window
    pace%w_hist(mod(k, int(pace_window, i8))) = w
    if (k < pace_window .or. .not. (w_end > w)) return
    mean_dt = (w - old)/pace_window
    if (.not. (mean_dt > 0.0_dp)) return
    remaining = (w_end - w)/mean_dt
    projected = real(k, dp) + remaining
    if (pace%predicted == 0.0_dp) pace%predicted = projected
    if (s%cfg%time%slow_factor > 0.0_dp .and. projected > pace_min_steps .and. &
        projected > s%cfg%time%slow_factor*pace%predicted) then
      write(text, '(a,es10.3e3,a,es10.3e3,a,es10.3e3,a,f0.1,a,es10.3e3,a,es9.2e3,a)') &
        ': at the pace of the last 16 steps (mean dt ', mean_dt, ') the run needs ', projected, &
        ' steps to t_end = ', s%cfg%time%t_end, ', ', projected/pace%predicted, 'x the ', pace%predicted, &
        ' its first steps predicted (&time slow_factor = ', s%cfg%time%slow_factor, '): a shrinking timestep'
      call warn('slow run', s%step, step_context(s, .false.)//trim(text))
    end if
    if (real(s%step, dp) + remaining > real(s%cfg%time%max_steps, dp)) then
      write(text, '(a,es10.3e3,a,es10.3e3,a,i0,a)') ': at the pace of the last 16 steps (mean dt ', mean_dt, &
        ') the run needs ', real(s%step, dp) + remaining, ' steps in all to t_end, beyond &time max_steps = ', &
        s%cfg%time%max_steps, ' (it will stop there)'
      call warn('step budget', s%step, step_context(s, .false.)//trim(text))
    end if
  end subroutine check_pace

  !> A new run's pace record (the next check_pace starts it).
  subroutine reset_pace()
    pace = pace_t()
  end subroutine reset_pace

  !> Time bins: a particle's own step dt (set by its `criterion`) below the floor (&time
  !> dt_min_fraction of the output interval, as the global step's floor): a collapsing
  !> timestep, a state error naming the particle, its step and the criterion.
  subroutine check_dt_floor(s, kind, id, dt, criterion, floor, ierr)
    type(state_t), intent(inout) :: s
    character(len=*), intent(in) :: kind, criterion
    integer(i8), intent(in) :: id
    real(dp), intent(in) :: dt, floor
    integer, intent(out) :: ierr
    character(len=msg_len) :: text
    ierr = 0
    if (.not. (dt < floor)) return
    s%dt_try = dt
    s%dt_criterion = criterion
    s%dt_particle = id
    write(text, '(a,i0,a,es11.4e3,a,es11.4e3,a,es9.2e3,a)') ': '//kind//' particle id ', id, ' needs dt = ', &
      dt, ' (its '//trim(criterion)//' criterion), below the floor ', floor, ' (&time dt_min_fraction = ', &
      s%cfg%time%dt_min_fraction, ' of the output interval): a collapsing timestep'
    call state_error(s, step_context(s, .true.)//trim(text), id, 'timestep', ierr, .true.)
  end subroutine check_dt_floor

  !> SPH (isotropic kernel) in 2D/3D, before a density sum (the positions drifted, the
  !> halo refreshed, the densities those of the last sum), every sampling_every steps: the
  !> second moment of each particle's kernel over its neighbours' volumes, Q_i = sum_j
  !> (m_j/rho_j) W(x_ij, h_i) x_ij x_ij^T, whose continuum value is (h_i^2/2) I for the
  !> Gaussian (PHYSICS.md §2.1; the volumes make it independent of density gradients).  Its smallest eigenvalue over h_i^2/2 measures how well the kernel
  !> spans the particles along its worst axis: a lattice compressed along one axis keeps
  !> its spacing along the others while h follows the density, and below ~0.7 spacings the
  !> lattice goes unstable from round-off (the 2D planar Noh, docs/stability.md).  More
  !> than sampled_fraction_warn of the gas below sampling_min is a warning, naming the
  !> worst particle.  Collective.
  subroutine check_sampling(s, pairs_i, pairs_j, n_pairs)
    type(state_t), intent(in) :: s
    integer, intent(in) :: pairs_i(:), pairs_j(:), n_pairs
    integer :: k, i, j, nd, n, n_bad, n_bad_all, e, a, b
    real(dp), allocatable :: q(:, :, :)
    real(dp) :: dx(3), r2, wi, wj, lam(3), vec(3, 3), ratio, worst(2), worst_all(2)
    character(len=msg_len) :: text
    nd = s%cfg%ndim
    if (nd < 2 .or. allocated(s%gas%h_lo) .or. mod(s%step, int(sampling_every, i8)) /= 0) return
    n = s%gas%n
    allocate(q(nd, nd, size(s%gas%m)))
    q = 0.0_dp
    dx = 0.0_dp
    do k = 1, n_pairs
      i = pairs_i(k)
      j = pairs_j(k)
      call min_image(s%cfg%box, s%gas%x(:, i), s%gas%x(:, j), dx(1:nd))
      r2 = sum(dx(1:nd)**2)
      wi = kernel_w(r2, 1.0_dp/s%gas%h(i)**nd, 1.0_dp/s%gas%h(i)**2)   ! C_D cancels in the ratio below
      wj = kernel_w(r2, 1.0_dp/s%gas%h(j)**nd, 1.0_dp/s%gas%h(j)**2)
      wi = wi*s%gas%m(j)/s%gas%rho(j)
      wj = wj*s%gas%m(i)/s%gas%rho(i)
      do b = 1, nd
        do a = 1, nd
          q(a, b, i) = q(a, b, i) + wi*dx(a)*dx(b)
          q(a, b, j) = q(a, b, j) + wj*dx(a)*dx(b)
        end do
      end do
    end do
    n_bad = 0
    worst = [huge(1.0_dp), -1.0_dp]
    do i = 1, n
      call sym_eigen(nd, q(:, :, i), lam(1:nd), vec(1:nd, 1:nd))
      ratio = kernel_norm(nd)*lam(1)/(0.5_dp*s%gas%h(i)**2)
      if (ratio < sampling_min) n_bad = n_bad + 1
      if (ratio < worst(1)) worst = [ratio, real(s%gas%id(i), dp)]
    end do
    n_bad_all = n_bad
    worst_all = worst
    n_bad_all = sum_across(s%dom, n_bad)
    call minloc_across(s%dom, worst_all)
    if (real(n_bad_all, dp) <= sampled_fraction_warn*real(max(1, s%n_gas_total), dp)) return
    write(text, '(a,i0,a,i0,a,f4.2,a,i0,a,f5.3,a)') ': ', n_bad_all, ' of ', s%n_gas_total, &
      ' gas particles have an isotropic kernel whose second moment along one axis is below ', sampling_min, &
      ' of the continuum''s (worst: particle id ', nint(worst_all(2), i8), ', ', worst_all(1), &
      '): the kernel spans too few particles across a compressed axis, where a particle lattice is unstable '// &
      '(raise h_factor to ~0.9 C^(1/D) for a compression C, or use ASPH; docs/stability.md)'
    call warn('kernel under-sampled', s%step + 1, step_context(s, .true.)//trim(text))
  end subroutine check_sampling

  !> A principal length at h_min or h_max (to round-off).
  logical function is_pinned(s, i)
    type(state_t), intent(in) :: s
    integer, intent(in) :: i
    is_pinned = s%gas%h_lo(i) <= s%cfg%asph%h_min*(1.0_dp + 1e-9_dp) .or. &
                s%gas%h_hi(i) >= s%cfg%asph%h_max*(1.0_dp - 1e-9_dp)
  end function is_pinned
end module asph_checks
