!> The KDK leapfrog (PHYSICS.md §1.4 with a = 1 in a static box), the timestep of §1.5,
!> and `evolve`, which advances the state to a target time.
!>
!> One step from t to t + dt:
!>   kick     v += dt/2 a,  u += dt/2 du/dt
!>   drift    x += dt v  (then wrap, or reflect at walls)
!>   forces   at t + dt with the predicted v + dt/2 a and u + dt/2 du/dt
!>   kick     v += dt/2 a', u += dt/2 du/dt'
!>   checks   (always on)
!>
!> With expansion = 'eds' the state is advanced in superconformal time tau (the scene's
!> times are scale factors, s%t = a): the comoving KDK of §1.4 in the variables of §1.3,
!> p = a^2 dx/dt, u~, with the exact factors of asph_cosmology (drift dtau, hydro kick
!> dtau/2 for gamma = 5/3, gravity kick int a dtau over each half step; a_(n+1/2) halves
!> tau).  With gravity = 'pm' gas and dark matter feel g~ from asph_gravity, kicked with
!> F_kick,g (dt/2 in a static box).
module asph_integrator
  use asph_kinds, only: dp, i8, msg_len, name_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_state, only: state_t
  use asph_box, only: wrap_or_reflect, box_volume
  use asph_kernel, only: eta_max
  use asph_neighbours, only: build_pairs, pairs_still_complete, max_displacement2, count_reuse
  use asph_smoothing, only: h_from_density, predict_h
  use asph_hydro, only: density_sum, force_sum, equation_of_state, force_options_t
  use asph_htensor, only: resolve_asph_limits, metric_from_h, derive_shape, evolve_metric, &
                          impose_volume_and_limits, ideal_h_blend, max_strain_rate
  use asph_viscosity, only: inverts_within
  use asph_particles, only: allocate_gas_extras, allocate_bins
  use asph_domain, only: min_across, max_across, all_across, agree_on_error, set_slabs
  use asph_exchange, only: migrate_gas, migrate_dm, build_halo, refresh_halo, keep_owned_gas, keep_owned_dm, &
                           dm_outside_slab, refresh_halo_ints
  use mpi_f08, only: MPI_Allreduce, MPI_Bcast, MPI_DOUBLE_PRECISION, MPI_MIN, MPI_MAX, MPI_SUM, MPI_INTEGER, &
                     MPI_INTEGER8, MPI_2DOUBLE_PRECISION, MPI_MINLOC
  use asph_checks, only: check_gas, check_dm, check_neighbours, check_clamps, is_pinned, step_context, &
                         state_error
  use asph_timers, only: timer_start, timer_stop, PH_NEIGHBOURS, PH_DENSITY, PH_FORCES, &
                         PH_INTEGRATE, PH_CHECKS, PH_TIMESTEP, PH_SMOOTHING, PH_GRAVITY
  use asph_cosmology, only: eds_tau, eds_a, eds_kick, eds_hubble_tau
  use asph_gravity, only: gravity_start, gravity_accelerations
  use asph_timebins, only: timeline_open, bin_ticks, w_at, bin_for_step, sync_bin, max_neighbour_bin
  implicit none
  private
  public :: start_run, evolve, compute_timestep

  !> Initial density/h iterations: h from the summed density, summed again.
  integer, parameter :: n_initial_h_iterations = 3

  !> The timestep criteria (gas_timestep, dm_timestep), named in error messages.
  integer, parameter :: C_COURANT = 1, C_FORCE = 2, C_TENSOR = 3, C_WALL = 4, C_DM_FORCE = 5, C_EXPANSION = 6
  character(len=name_len), parameter :: criterion_names(6) = [character(len=name_len) :: 'courant', 'force', &
    'tensor', 'wall', 'dark-matter force', 'expansion']

contains

  !> Check the loaded particles, share them out over the slabs and compute the forces of
  !> the initial state.  Every rank must have loaded the same particles.
  subroutine start_run(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: it
    logical :: fresh_tensors
    ierr = 0
    call check_gas(s, .true., ierr)
    if (ierr == 0) call check_same_particles_everywhere(s, ierr)
    if (ierr /= 0) return
    s%n_gas_total = s%gas%n
    s%n_dm_total = s%dm%n
    call start_gravity_and_expansion(s, ierr)
    if (ierr /= 0) return
    if (has_gas(s)) then
      s%rho_bar_gas = sum(s%gas%m)/box_volume(s%cfg%box)
      fresh_tensors = aniso(s) .and. .not. allocated(s%gas%metric)
      call allocate_gas_extras(s%gas, s%cfg%ndim, aniso(s), needs_gradient(s), switched(s), &
                               aniso(s) .and. s%cfg%asph%ideal_h_weight > 0.0_dp, &
                               s%cfg%phys%gravity /= 'none')
      if (aniso(s)) then
        call resolve_asph_limits(s%cfg%asph, s%cfg%box%size(1:s%cfg%ndim))
        call check_asph_limits(s, ierr)
        if (ierr /= 0) return
        if (fresh_tensors) then      ! no tensors given with the particles: start isotropic
          do it = 1, s%gas%n
            s%gas%metric(:, :, it) = metric_from_h(s%cfg%ndim, s%gas%h(it))
          end do
        end if
        call update_shapes(s)
      end if
      s%gas%vf = s%gas%v
      s%gas%uf = s%gas%u
    end if
    call share_out(s)
    call gravity_pass(s, ierr)
    if (ierr /= 0) return
    if (.not. has_gas(s)) then     ! dark matter only: no neighbour search, no hydro
      s%forces_ready = .true.
      return
    end if
    do it = 1, n_initial_h_iterations
      call density_pass(s, ierr)
      if (ierr /= 0) return
    end do
    if (switched(s)) s%gas%visc_on = 0.0_dp
    call hydro_forces(s, 0.0_dp, ierr)
    if (ierr /= 0) return
    if (switched(s)) then          ! the switch needs a velocity gradient: evaluate again
      call update_switch(s)
      call hydro_forces(s, 0.0_dp, ierr)
      if (ierr /= 0) return
    end if
    s%forces_ready = .true.
  end subroutine start_run

  !> The slabs (the PM's planes with gravity = 'pm', else equal cuts of the slab axis), and
  !> each rank keeps its own particles, in cell order (asph_exchange).
  subroutine share_out(s)
    type(state_t), intent(inout) :: s
    integer :: nd
    nd = s%cfg%ndim
    if (s%grav%pm%ready .and. s%grav%pm%distributed) then
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic, s%grav%pm%start_all, s%grav%pm%n)
      s%order_cells = s%grav%pm%n
    else
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic)
      s%order_cells = max(1, nint(real(max(1, s%n_gas_total + s%n_dm_total), dp)**(1.0_dp/nd)))
      if (s%grav%pm%ready) s%order_cells = s%grav%pm%n
    end if
    if (allocated(s%gas%m)) then
      call keep_owned_gas(s%dom, nd, s%gas)
      call migrate_gas(s%dom, nd, s%cfg%box%size, s%order_cells, s%gas)   ! the cell order
    end if
    if (allocated(s%dm%m)) then
      call keep_owned_dm(s%dom, nd, s%dm)
      call migrate_dm(s%dom, nd, s%cfg%box%size, s%order_cells, s%dm)
    end if
    s%shared_out = .true.
  end subroutine share_out

  !> The engine shares out what every rank loaded: the ranks must agree on it (a cheap
  !> fingerprint: the counts and the sums of masses and positions).
  subroutine check_same_particles_everywhere(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    real(dp) :: f(4), lo(4), hi(4)
    integer :: e
    ierr = 0
    if (s%dom%nranks == 1) return
    f = 0.0_dp
    f(1) = s%gas%n
    f(2) = s%dm%n
    if (s%gas%n > 0) f(3) = sum(s%gas%m) + sum(s%gas%x)
    if (s%dm%n > 0) f(4) = sum(s%dm%m) + sum(s%dm%x)
    call MPI_Allreduce(f, lo, 4, MPI_DOUBLE_PRECISION, MPI_MIN, s%dom%comm, e)
    call MPI_Allreduce(f, hi, 4, MPI_DOUBLE_PRECISION, MPI_MAX, s%dom%comm, e)
    if (any(lo /= hi)) call raise_error(ERR_INPUT, 'the MPI ranks loaded different particles: every rank '// &
                                        'must load the same initial conditions (the engine shares them out)', ierr)
  end subroutine check_same_particles_everywhere

  !> Advance toward t_target by at most max_new_steps steps; `reached` tells whether the
  !> state is now at t_target.  Steps are never shortened except to land on t_target, so
  !> the sequence of steps does not depend on how often the caller asks.
  subroutine evolve(s, t_target, max_new_steps, reached, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: t_target
    integer, intent(in) :: max_new_steps
    logical, intent(out) :: reached
    integer, intent(out) :: ierr
    integer :: k
    real(dp) :: dt, w, w_target
    logical :: landing
    character(len=msg_len) :: text
    ierr = 0
    reached = .false.
    if (.not. s%forces_ready) then
      call start_run(s, ierr)
      if (ierr /= 0) return
    end if
    if (s%cfg%time%timestep == 'bins') then
      call evolve_bins(s, t_target, max_new_steps, reached, ierr)
      return
    end if
    do k = 1, max_new_steps
      if (s%t >= t_target) exit
      call check_step_budget(s, ierr)
      if (ierr /= 0) return
      dt = compute_timestep(s)
      w = s%t                              ! the integration variable: t, or tau
      w_target = t_target
      if (expanding(s)) then
        w = s%tau
        w_target = eds_tau(t_target)
      end if
      s%dt_try = dt
      landing = w + dt >= w_target
      if (.not. landing .and. dt < dt_floor(s, t_target)) then   ! a collapsing timestep
        write(text, '(a,es11.4e3,a,es9.2e3,a)') ': the timestep fell below its floor ', dt_floor(s, t_target), &
          ' (&time dt_min_fraction = ', s%cfg%time%dt_min_fraction, ' of the output interval)'
        call state_error(s, step_context(s, .true.)//trim(text), s%dt_particle, 'timestep', ierr, .true.)
        return
      end if
      if (landing) then
        dt = w_target - w
      else if (w + 2.0_dp*dt > w_target) then
        dt = 0.5_dp*(w_target - w)         ! two even steps rather than a sliver
      end if
      if (dt < s%dt_try) s%dt_criterion = 'output time'
      s%dt_try = dt
      call kdk_step(s, dt, ierr)
      if (ierr /= 0) return
      if (landing) then                    ! exactly, whatever the round-off of t + dt
        s%t = t_target
        if (expanding(s)) s%tau = w_target
      end if
    end do
    reached = s%t >= t_target
  end subroutine evolve

  !> &time max_steps spent: a state error naming the step (both integrators).
  subroutine check_step_budget(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    character(len=msg_len) :: text
    ierr = 0
    if (s%step < s%cfg%time%max_steps) return
    write(text, '(a,i0,a)') ': the run reached max_steps = ', s%cfg%time%max_steps, &
      ' (raise &time max_steps, or look for a collapsing timestep)'
    call state_error(s, step_context(s, .true.)//trim(text), s%dt_particle, 'steps', ierr, .true.)
  end subroutine check_step_budget

  ! ================================================================ time bins
  !> timestep = 'bins': advance toward t_target by at most max_new_steps steps of the
  !> smallest active bin (asph_timebins).  Blocks end on t_target (or every dt_max), where
  !> every particle is synchronised; a block in progress is resumed by the next call.
  subroutine evolve_bins(s, t_target, max_new_steps, reached, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: t_target
    integer, intent(in) :: max_new_steps
    logical, intent(out) :: reached
    integer, intent(out) :: ierr
    integer :: k
    ierr = 0
    do k = 1, max_new_steps
      if (s%t >= t_target .and. .not. s%tl%open) exit
      call check_step_budget(s, ierr)
      if (ierr /= 0) return
      if (.not. s%tl%open) then
        call open_block(s, t_target, ierr)
        if (ierr /= 0) return
      end if
      call bins_step(s, ierr)
      if (ierr /= 0) return
      if (.not. s%tl%open .and. s%tl%w0 + s%tl%dw >= w_of_t(s, t_target)) then
        s%t = t_target                      ! exactly, whatever the round-off of the clock
        if (expanding(s)) s%tau = eds_tau(t_target)
      end if
    end do
    reached = s%t >= t_target .and. .not. s%tl%open
  end subroutine evolve_bins

  !> The integration variable at scene time t: t, or tau(a) with expansion.
  real(dp) function w_of_t(s, t)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: t
    w_of_t = t
    if (expanding(s)) w_of_t = eds_tau(t)
  end function w_of_t

  !> The integration variable now.
  real(dp) function w_now(s)
    type(state_t), intent(in) :: s
    w_now = s%t
    if (expanding(s)) w_now = s%tau
  end function w_now

  !> Kick factors over [w1, w2]: hydro (dw; F_kick,h = F_drift for gamma = 5/3 in tau) and
  !> gravity (dw, or int a dtau = F_kick,g with expansion), PHYSICS.md §1.4.
  subroutine kick_factors(s, w1, w2, kh, kg)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: w1, w2
    real(dp), intent(out) :: kh, kg
    kh = w2 - w1
    kg = kh
    if (expanding(s)) kg = eds_kick(eds_a(w1), eds_a(w2))
  end subroutine kick_factors

  !> A new block from now to t_target (or dt_max ahead): every particle is synchronised and
  !> has the forces of the present state; each takes its bin and its first half kick.
  subroutine open_block(s, t_target, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: t_target
    integer, intent(out) :: ierr
    real(dp) :: w, dw
    w = w_now(s)
    dw = w_of_t(s, t_target) - w
    if (s%cfg%time%dt_max > 0.0_dp) dw = min(dw, s%cfg%time%dt_max)
    call timeline_open(s%tl, w, dw, s%cfg%time%max_bins)
    if (has_gas(s)) then
      if (.not. allocated(s%gas%tbin)) call allocate_bins(size(s%gas%m), s%gas%tbin, s%gas%ti_beg, s%gas%ti_end)
      s%gas%ti_end = 0              ! all active at tick 0
      s%gas%ti_beg = 0
    end if
    if (allocated(s%dm%m)) then
      if (.not. allocated(s%dm%tbin)) call allocate_bins(size(s%dm%m), s%dm%tbin, s%dm%ti_beg, s%dm%ti_end)
      s%dm%ti_end = 0
      s%dm%ti_beg = 0
    end if
    call new_steps(s, ierr)
  end subroutine open_block

  !> One step of the smallest active bin (KDK per bin, PHYSICS.md §1.4 on each particle's
  !> own interval): everyone drifts to the next tick where a step ends; the velocities and
  !> energies the forces see are predicted to it (v + K(t_mid, t) a, u + (t - t_mid) du/dt,
  !> from each particle's last kick); the gravity of the present positions and the hydro
  !> forces of the active particles; their closing half kick; then their new steps.
  subroutine bins_step(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer(i8) :: ti_next, local
    real(dp) :: w_old, w_new, fd, kh, kg, w_mid
    real(dp), allocatable :: gacc_kept(:, :), dmacc_kept(:, :)
    logical :: gravity
    integer :: i, n
    ierr = 0
    gravity = s%cfg%phys%gravity /= 'none'
    call timer_start(s%timers, PH_INTEGRATE)
    local = s%tl%nticks
    if (has_gas(s)) then
      if (s%gas%n > 0) local = min(local, minval(s%gas%ti_end(1:s%gas%n)))
    end if
    if (s%dm%n > 0) local = min(local, minval(s%dm%ti_end(1:s%dm%n)))
    ti_next = nint(min_across(s%dom, real(local, dp)), i8)     ! exact: ticks < 2^53
    w_old = w_now(s)
    w_new = w_at(s%tl, real(ti_next, dp))
    fd = w_new - w_old
    s%tl%ti = ti_next
    if (has_gas(s)) then
      n = s%gas%n
      s%gas%x(:, 1:n) = s%gas%x(:, 1:n) + fd*s%gas%v(:, 1:n)
      call wrap_or_reflect(s%cfg%box, s%gas%x(:, 1:n), s%gas%v(:, 1:n))
      do i = 1, n                     ! the state the forces see, from each particle's last kick
        w_mid = w_at(s%tl, 0.5_dp*real(s%gas%ti_beg(i) + s%gas%ti_end(i), dp))
        call kick_factors(s, w_mid, w_new, kh, kg)
        s%gas%vf(:, i) = s%gas%v(:, i) + kh*s%gas%acc(:, i)
        if (gravity) s%gas%vf(:, i) = s%gas%vf(:, i) + kg*s%gas%gacc(:, i)
        s%gas%uf(i) = s%gas%u(i) + kh*s%gas%dudt(i)
      end do
    end if
    if (allocated(s%dm%m)) then
      s%dm%x = s%dm%x + fd*s%dm%v
      call wrap_or_reflect(s%cfg%box, s%dm%x, s%dm%v)
      if (dm_outside_slab(s%dom, s%dm)) call migrate_dm(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%dm)
    end if
    if (expanding(s)) then
      s%tau = w_new
      s%t = eds_a(w_new)
      s%hubble_tau = eds_hubble_tau(s%t)
    else
      s%t = w_new
    end if
    call timer_stop(s%timers, PH_INTEGRATE)

    ! the long-range force of the present positions, kept by the active particles only
    if (gravity) then
      if (has_gas(s)) gacc_kept = s%gas%gacc(:, 1:s%gas%n)
      if (allocated(s%dm%m)) dmacc_kept = s%dm%acc
      call gravity_pass(s, ierr)
      if (ierr /= 0) return
      if (has_gas(s)) then
        do i = 1, s%gas%n
          if (s%gas%ti_end(i) /= ti_next) s%gas%gacc(:, i) = gacc_kept(:, i)
        end do
      end if
      if (allocated(s%dm%m)) then
        do i = 1, s%dm%n
          if (s%dm%ti_end(i) /= ti_next) s%dm%acc(:, i) = dmacc_kept(:, i)
        end do
      end if
    end if
    if (has_gas(s)) then
      call hydro_forces(s, fd, ierr, bins=.true.)
      if (ierr /= 0) return
    end if

    call timer_start(s%timers, PH_INTEGRATE)
    if (has_gas(s)) then              ! the closing half kick of the active particles
      do i = 1, s%gas%n
        if (s%gas%ti_end(i) /= ti_next) cycle
        w_mid = w_at(s%tl, 0.5_dp*real(s%gas%ti_beg(i) + s%gas%ti_end(i), dp))
        call kick_factors(s, w_mid, w_new, kh, kg)
        s%gas%v(:, i) = s%gas%v(:, i) + kh*s%gas%acc(:, i)
        if (gravity) s%gas%v(:, i) = s%gas%v(:, i) + kg*s%gas%gacc(:, i)
        s%gas%u(i) = s%gas%u(i) + kh*s%gas%dudt(i)
        s%tl%gas_updates = s%tl%gas_updates + 1
      end do
    end if
    if (allocated(s%dm%m)) then
      do i = 1, s%dm%n
        if (s%dm%ti_end(i) /= ti_next) cycle
        w_mid = w_at(s%tl, 0.5_dp*real(s%dm%ti_beg(i) + s%dm%ti_end(i), dp))
        call kick_factors(s, w_mid, w_new, kh, kg)
        s%dm%v(:, i) = s%dm%v(:, i) + kg*s%dm%acc(:, i)
        s%tl%dm_updates = s%tl%dm_updates + 1
      end do
    end if
    s%dt = fd
    s%step = s%step + 1
    s%tl%syncs = s%tl%syncs + 1
    call timer_stop(s%timers, PH_INTEGRATE)

    call timer_start(s%timers, PH_CHECKS)
    call check_gas(s, .false., ierr)
    if (ierr == 0) call check_dm(s, .false., ierr)
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_CHECKS)
    if (ierr /= 0) return
    if (ti_next >= s%tl%nticks) then  ! the block's end: all synchronised
      s%tl%open = .false.
      return
    end if
    call new_steps(s, ierr)
  end subroutine bins_step

  !> The particles whose step ended at the present tick take a new one: the bin of their
  !> own criteria (gas_timestep, dm_timestep), no coarser than the tick allows (a larger
  !> step only where its grid meets the present tick), and for gas the limiter: no bin more
  !> than 2 coarser than a kernel neighbour's (dt ratio <= 4).  An inactive gas particle
  !> whose active neighbour now has a bin more than 2 finer is woken (Saitoh & Makino 2009):
  !> its step ends at that neighbour's next step, and its opening half kick is corrected to
  !> the shortened step (Durier & Dalla Vecchia 2012), so that it has received exactly
  !> K(t_begin, t_mid') when its new midpoint t_mid' is reached.  Then the opening half
  !> kick of the new steps.  Collective.
  subroutine new_steps(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: i, n, kb
    integer(i8) :: ti, t_wake
    integer, allocatable :: kmax(:)
    logical, allocatable :: active(:), all_gas(:)
    real(dp), allocatable :: reach(:)
    real(dp) :: w, w_mid, w_beg, kh, kg, kh_old, kg_old, w_mid_old
    logical :: gravity
    ierr = 0
    call timer_start(s%timers, PH_TIMESTEP)
    gravity = s%cfg%phys%gravity /= 'none'
    ti = s%tl%ti
    w = w_at(s%tl, real(ti, dp))
    if (has_gas(s)) then
      n = s%gas%n
      active = s%gas%ti_end == ti      ! own and halo copies (refreshed by the force pass)
      do i = 1, n
        if (.not. active(i)) cycle
        kb = bin_for_step(s%tl, gas_timestep(s, i))
        if (kb > s%tl%max_bins) then
          call report_too_deep(s, 'gas', s%gas%id(i), gas_timestep(s, i), ierr)
          exit
        end if
        s%gas%tbin(i) = max(kb, sync_bin(s%tl, ti))
      end do
      call agree_on_error(s%dom, ierr)
      if (ierr /= 0) then
        call timer_stop(s%timers, PH_TIMESTEP)
        return
      end if
      ! the limiter: the neighbours' present bins (the active ones' new ones)
      if (.not. s%cfg%time%bin_limiter) then
        call open_steps(s, active, w, gravity)
        call timer_stop(s%timers, PH_TIMESTEP)
        call new_dm_steps(s, ierr)
        return
      end if
      if (aniso(s)) then
        reach = eta_max*s%gas%h_hi
      else
        reach = eta_max*s%gas%h
      end if
      allocate(kmax(size(s%gas%m)), all_gas(size(s%gas%m)))
      all_gas = .true.
      call refresh_halo_ints(s%dom, n, s%halo, s%gas%tbin)
      call max_neighbour_bin(s%cfg%box, s%gas%x, reach, s%pairs, s%gas%tbin, active, all_gas, kmax)
      do i = 1, n
        if (active(i)) s%gas%tbin(i) = min(s%tl%max_bins, max(s%gas%tbin(i), kmax(i) - 2))
      end do
      ! wake-up: an inactive particle with an active neighbour more than 2 bins finer
      call refresh_halo_ints(s%dom, n, s%halo, s%gas%tbin)
      call max_neighbour_bin(s%cfg%box, s%gas%x, reach, s%pairs, s%gas%tbin, active, active, kmax)
      do i = 1, n
        if (active(i) .or. kmax(i) - 2 <= s%gas%tbin(i)) cycle
        t_wake = ti + bin_ticks(s%tl, kmax(i))
        if (t_wake >= s%gas%ti_end(i)) cycle
        w_beg = w_at(s%tl, real(s%gas%ti_beg(i), dp))
        w_mid_old = w_at(s%tl, 0.5_dp*real(s%gas%ti_beg(i) + s%gas%ti_end(i), dp))
        w_mid = w_at(s%tl, 0.5_dp*real(s%gas%ti_beg(i) + t_wake, dp))
        call kick_factors(s, w_beg, w_mid_old, kh_old, kg_old)
        call kick_factors(s, w_beg, w_mid, kh, kg)
        s%gas%v(:, i) = s%gas%v(:, i) + (kh - kh_old)*s%gas%acc(:, i)
        if (gravity) s%gas%v(:, i) = s%gas%v(:, i) + (kg - kg_old)*s%gas%gacc(:, i)
        s%gas%u(i) = s%gas%u(i) + (kh - kh_old)*s%gas%dudt(i)
        s%gas%ti_end(i) = t_wake
        s%gas%tbin(i) = kmax(i) - 2
        s%tl%wakes = s%tl%wakes + 1
      end do
      call open_steps(s, active, w, gravity)
    end if
    call timer_stop(s%timers, PH_TIMESTEP)
    call new_dm_steps(s, ierr)
  end subroutine new_steps

  !> The opening half kick of the active gas particles' new steps (bins set).
  subroutine open_steps(s, active, w, gravity)
    type(state_t), intent(inout) :: s
    logical, intent(in) :: active(:), gravity
    real(dp), intent(in) :: w
    integer :: i
    integer(i8) :: ti
    real(dp) :: w_mid, kh, kg
    ti = s%tl%ti
    do i = 1, s%gas%n
      if (.not. active(i)) cycle
      s%gas%ti_beg(i) = ti
      s%gas%ti_end(i) = ti + bin_ticks(s%tl, s%gas%tbin(i))
      w_mid = w_at(s%tl, 0.5_dp*real(ti + s%gas%ti_end(i), dp))
      call kick_factors(s, w, w_mid, kh, kg)
      s%gas%v(:, i) = s%gas%v(:, i) + kh*s%gas%acc(:, i)
      if (gravity) s%gas%v(:, i) = s%gas%v(:, i) + kg*s%gas%gacc(:, i)
      s%gas%u(i) = s%gas%u(i) + kh*s%gas%dudt(i)
    end do
  end subroutine open_steps

  !> The dark matter whose step ended takes a new one: its own criteria (force and
  !> expansion), no coarser than the tick allows; no limiter (collisionless).  Collective.
  subroutine new_dm_steps(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(inout) :: ierr
    integer :: i, kb
    integer(i8) :: ti
    real(dp) :: w, w_mid, kh, kg
    if (ierr /= 0 .or. .not. allocated(s%dm%m)) return
    call timer_start(s%timers, PH_TIMESTEP)
    ti = s%tl%ti
    w = w_at(s%tl, real(ti, dp))
    if (allocated(s%dm%m)) then
      do i = 1, s%dm%n
        if (s%dm%ti_end(i) /= ti) cycle
        kb = bin_for_step(s%tl, dm_timestep(s, i))
        if (kb > s%tl%max_bins) then
          call report_too_deep(s, 'dark-matter', s%dm%id(i), dm_timestep(s, i), ierr)
          exit
        end if
        s%dm%tbin(i) = max(kb, sync_bin(s%tl, ti))
        s%dm%ti_beg(i) = ti
        s%dm%ti_end(i) = ti + bin_ticks(s%tl, s%dm%tbin(i))
        w_mid = w_at(s%tl, 0.5_dp*real(ti + s%dm%ti_end(i), dp))
        call kick_factors(s, w, w_mid, kh, kg)
        s%dm%v(:, i) = s%dm%v(:, i) + kg*s%dm%acc(:, i)
      end do
      call agree_on_error(s%dom, ierr)
    end if
    call timer_stop(s%timers, PH_TIMESTEP)
  end subroutine new_dm_steps

  subroutine report_too_deep(s, kind, id, dt, ierr)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind
    integer(i8), intent(in) :: id
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    character(len=msg_len) :: text
    write(text, '(a,i0,a,es12.5e3,a,i0,a)') ': '//kind//' particle id ', id, &
      ' needs dt = ', dt, ', finer than the deepest bin (&time max_bins = ', s%tl%max_bins, &
      '): raise max_bins, or look for a collapsing timestep'
    call state_error(s, step_context(s, .true.)//trim(text), id, 'timestep', ierr, .true.)
  end subroutine report_too_deep

  !> One step of dt in the integration variable (t, or tau with expansion), PHYSICS.md §1.4:
  !>   kick   p += F_kick,h(a_n, a_h) A + F_kick,g(a_n, a_h) g~,  u += F_drift(a_n, a_h) du/dtau
  !>   drift  x += F_drift(a_n, a_n+1) p  (then wrap, or reflect at walls)
  !>   forces at n+1 with the predicted p + F_kick,h(a_h, a_n+1) A + F_kick,g(a_h, a_n+1) g~
  !>   kick   with the factors of (a_h, a_n+1)
  !> In a static box every kick factor is dt/2 and the drift dt (the arithmetic of the
  !> foundation's step, bit for bit).
  subroutine kdk_step(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    real(dp) :: fd, kh1, kh2, kg1, kg2, a_new, tau_new
    logical :: gravity
    integer :: n
    ierr = 0
    gravity = s%cfg%phys%gravity /= 'none'
    call timer_start(s%timers, PH_INTEGRATE)
    call step_factors(s, dt, fd, kh1, kh2, kg1, kg2, a_new, tau_new)
    if (has_gas(s)) then          ! the own particles; the halo copies are refreshed later
      n = s%gas%n
      associate (x => s%gas%x(:, 1:n), v => s%gas%v(:, 1:n), u => s%gas%u(1:n), acc => s%gas%acc(:, 1:n), &
                 dudt => s%gas%dudt(1:n))
        v = v + kh1*acc
        if (gravity) v = v + kg1*s%gas%gacc(:, 1:n)
        u = u + kh1*dudt
        x = x + fd*v
        call wrap_or_reflect(s%cfg%box, x, v)
        s%gas%vf(:, 1:n) = v + kh2*acc
        if (gravity) s%gas%vf(:, 1:n) = s%gas%vf(:, 1:n) + kg2*s%gas%gacc(:, 1:n)
        s%gas%uf(1:n) = u + kh2*dudt
      end associate
    end if
    if (allocated(s%dm%m)) then
      s%dm%v = s%dm%v + kg1*s%dm%acc
      s%dm%x = s%dm%x + fd*s%dm%v
      call wrap_or_reflect(s%cfg%box, s%dm%x, s%dm%v)
      if (dm_outside_slab(s%dom, s%dm)) call migrate_dm(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%dm)
    end if
    if (expanding(s)) s%hubble_tau = eds_hubble_tau(a_new)   ! the forces are those at a_n+1
    call timer_stop(s%timers, PH_INTEGRATE)

    call forces(s, dt, ierr)
    if (ierr /= 0) return

    call timer_start(s%timers, PH_INTEGRATE)
    if (has_gas(s)) then
      n = s%gas%n
      s%gas%v(:, 1:n) = s%gas%v(:, 1:n) + kh2*s%gas%acc(:, 1:n)
      if (gravity) s%gas%v(:, 1:n) = s%gas%v(:, 1:n) + kg2*s%gas%gacc(:, 1:n)
      s%gas%u(1:n) = s%gas%u(1:n) + kh2*s%gas%dudt(1:n)
    end if
    if (allocated(s%dm%m)) s%dm%v = s%dm%v + kg2*s%dm%acc
    if (expanding(s)) then
      s%t = a_new
      s%tau = tau_new
    else
      s%t = s%t + dt
    end if
    s%dt = dt
    s%step = s%step + 1
    call timer_stop(s%timers, PH_INTEGRATE)

    call timer_start(s%timers, PH_CHECKS)
    call check_gas(s, .false., ierr)
    if (ierr == 0) call check_dm(s, .false., ierr)
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_CHECKS)
  end subroutine kdk_step

  !> Drift and half-step kick factors of a step dt (§1.4).  EdS: the step is in tau, so the
  !> drift is dt and the hydro kicks (F_kick,h = F_drift, gamma = 5/3) are the half steps
  !> in tau; the gravity kicks are int a dtau = 2 (a2^1/2 - a1^1/2) over each half.
  subroutine step_factors(s, dt, fd, kh1, kh2, kg1, kg2, a_new, tau_new)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: dt
    real(dp), intent(out) :: fd, kh1, kh2, kg1, kg2, a_new, tau_new
    real(dp) :: a_half
    fd = dt
    kh1 = 0.5_dp*dt
    kh2 = 0.5_dp*dt
    kg1 = kh1
    kg2 = kh2
    a_new = s%t
    tau_new = s%tau
    if (.not. expanding(s)) return
    tau_new = s%tau + dt
    a_half = eds_a(s%tau + 0.5_dp*dt)
    a_new = eds_a(tau_new)
    kh2 = dt - kh1
    kg1 = eds_kick(s%t, a_half)
    kg2 = eds_kick(a_half, a_new)
  end subroutine step_factors

  !> Gravity (PM: gas and dark matter together) and the hydro forces of the current state.
  subroutine forces(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    call gravity_pass(s, ierr)
    if (ierr /= 0) return
    if (has_gas(s)) call hydro_forces(s, dt, ierr)
  end subroutine forces

  !> g~ of the own gas and dark matter, when the scene has gravity.  Collective.
  subroutine gravity_pass(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    ierr = 0
    if (s%cfg%phys%gravity == 'none') return
    call timer_start(s%timers, PH_GRAVITY)
    call gravity_accelerations(s%grav, s%dom, s%cfg%ndim, s%gas, s%dm, ierr)
    call timer_stop(s%timers, PH_GRAVITY)
    call agree_on_error(s%dom, ierr)
  end subroutine gravity_pass

  !> The dark matter's initial check, the EdS clock (tau, d ln a/d tau) and its checks, and
  !> with gravity the PM mesh (the initial accelerations follow once the particles are
  !> shared out over its slabs).
  subroutine start_gravity_and_expansion(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    real(dp) :: total
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%phys%hydro /= 'none' .and. s%gas%n == 0) then
      call raise_error(ERR_INPUT, 'the scene has gas (hydro = '''//trim(s%cfg%phys%hydro)// &
                       ''') but no gas particles were loaded', ierr)
      return
    end if
    if (s%cfg%phys%dark_matter .neqv. s%dm%n > 0) then
      call raise_error(ERR_INPUT, 'the scene''s dark_matter and the loaded dark-matter particles disagree', ierr)
      return
    end if
    call check_dm(s, .true., ierr)
    if (ierr /= 0) return
    s%hubble_tau = 0.0_dp
    if (expanding(s)) then
      if (abs(s%t - s%cfg%time%a_start) > 1.0e-12_dp*s%cfg%time%a_start) then
        write(text, '(a,es16.9,a,es16.9)') 'the initial conditions are at scale factor ', s%t, &
          ', the scene''s &time a_start is ', s%cfg%time%a_start
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
      total = 0.0_dp
      if (s%gas%n > 0) total = total + sum(s%gas%m)
      if (s%dm%n > 0) total = total + sum(s%dm%m)
      if (abs(total/box_volume(s%cfg%box) - 1.0_dp) > 1.0e-9_dp) then
        write(text, '(a,es16.9,a)') 'expansion = ''eds'': the mean total comoving density is ', &
          total/box_volume(s%cfg%box), '; the code units of PHYSICS.md 1.6 need 1 (masses sum to 1)'
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
      s%tau = eds_tau(s%t)
      s%hubble_tau = eds_hubble_tau(s%t)
    end if
    if (s%cfg%phys%gravity == 'none') return
    call timer_start(s%timers, PH_GRAVITY)
    call gravity_start(s%grav, s%cfg%pm, s%cfg%ndim, s%cfg%box%size(1), s%dom, ierr, &
                       s%cfg%phys%gravity == 'sheets', s%gas%n + s%dm%n)
    call timer_stop(s%timers, PH_GRAVITY)
  end subroutine start_gravity_and_expansion

  logical function expanding(s)
    type(state_t), intent(in) :: s
    expanding = s%cfg%phys%expansion == 'eds'
  end function expanding

  logical function has_gas(s)
    type(state_t), intent(in) :: s
    has_gas = s%cfg%phys%hydro /= 'none'
  end function has_gas

  !> A pair list complete for kernel radii 3h: reused while it still is (on every rank:
  !> the test uses the largest displacement of any particle), else rebuilt with radii
  !> 3h (1 + skin): the particles migrate to their slabs, the halo is rebuilt for these
  !> radii, and the pairs are listed.  Collective.
  subroutine ensure_pairs(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    real(dp) :: d2max, eta_cut
    real(dp), allocatable :: radius(:)
    logical :: ok, local
    ierr = 0
    call timer_start(s%timers, PH_NEIGHBOURS)
    d2max = max_across(s%dom, max_displacement2(s%cfg%box, s%gas%x, s%pairs))
    local = s%cfg%time%timestep == 'bins'    ! the sharper, local test (the global step keeps its own)
    if (aniso(s)) then            ! pairs inside either ellipsoid |G x| < 3 (1 + skin)
      ok = pairs_still_complete(s%cfg%box, s%cfg%neighbours, s%gas%x, eta_max*s%gas%h_hi, s%pairs, d2max, &
                                s%gas%gmap, s%gas%h_lo, local=local)
    else
      ok = pairs_still_complete(s%cfg%box, s%cfg%neighbours, s%gas%x, eta_max*s%gas%h, s%pairs, d2max, local=local)
    end if
    if (all_across(s%dom, ok)) then
      call count_reuse(s%pairs)
      call timer_stop(s%timers, PH_NEIGHBOURS)
      return
    end if
    eta_cut = eta_max*(1.0_dp + s%cfg%neighbours%skin)
    if (s%dom%nranks > 1 .or. s%cfg%time%timestep /= 'bins') &
      call migrate_gas(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%gas)
    if (aniso(s)) then
      radius = eta_cut*s%gas%h_hi(1:s%gas%n)
    else
      radius = eta_cut*s%gas%h(1:s%gas%n)
    end if
    call build_halo(s%dom, s%cfg%ndim, radius, s%gas, s%halo)
    if (aniso(s)) then
      call build_pairs(s%cfg%box, s%gas%x, eta_cut*s%gas%h_hi, 1, size(s%gas%m), s%pairs, ierr, s%gas%metric, &
                       eta_cut, s%gas%n)
    else
      call build_pairs(s%cfg%box, s%gas%x, eta_cut*s%gas%h, 1, size(s%gas%m), s%pairs, ierr, n_owned=s%gas%n)
    end if
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_NEIGHBOURS)
  end subroutine ensure_pairs

  !> Density with h (or the ASPH tensor) carried over dt by the flow, then h (or the
  !> tensor's volume) from that density, the shock-tracking switch, and the forces, all
  !> with the velocity and energy in gas%vf, gas%uf.  dt = 0: the forces only.
  !> Time bins (`bins`): every particle's h (or tensor) is carried over dt, the drift since
  !> the last tick, and an inactive particle's density is predicted with its last div v
  !> (rho <- rho exp(-dt div v)); the density sum, h from it, the switch and the forces are
  !> those of the active particles only.
  subroutine hydro_forces(s, dt, ierr, bins)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    logical, intent(in), optional :: bins
    integer :: i, n
    logical :: by_bins
    ierr = 0
    n = s%gas%n
    by_bins = .false.
    if (present(bins)) by_bins = bins
    if (dt > 0.0_dp) then
      call timer_start(s%timers, PH_SMOOTHING)
      if (aniso(s)) then          ! M <- E^T M E with the last velocity gradient (eq. 3.3)
        do i = 1, n
          call evolve_metric(s%cfg%ndim, dt, s%gas%sigma(:, :, i), s%gas%metric(:, :, i))
          call derive_shape(s%cfg%ndim, s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), &
                            s%gas%h_hi(i), s%gas%h(i))
        end do
      else
        call predict_h(s%cfg%smoothing, s%cfg%ndim, dt, s%gas%divv(1:n), s%gas%h(1:n))
      end if
      if (by_bins) then
        where (s%gas%ti_end(1:n) /= s%tl%ti) s%gas%rho(1:n) = s%gas%rho(1:n)*exp(-dt*s%gas%divv(1:n))
      end if
      call timer_stop(s%timers, PH_SMOOTHING)
      call density_pass(s, ierr, by_bins)
      if (ierr /= 0) return
      if (switched(s)) call update_switch(s, by_bins)
    end if
    call force_pass(s, dt, ierr, by_bins)
  end subroutine hydro_forces

  !> Time bins: the gas particles (own and halo copies) whose step ends at the present tick.
  function active_gas(s) result(active)
    type(state_t), intent(in) :: s
    logical, allocatable :: active(:)
    active = s%gas%ti_end == s%tl%ti
  end function active_gas

  !> Before every pair sum: the halo takes its owners' present values, then the pair list is
  !> checked (and if need be rebuilt) for them.  Collective.
  subroutine refresh_and_check_pairs(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    call timer_start(s%timers, PH_NEIGHBOURS)
    call refresh_halo(s%dom, s%cfg%ndim, s%gas, s%halo)
    call timer_stop(s%timers, PH_NEIGHBOURS)
    call ensure_pairs(s, ierr)
  end subroutine refresh_and_check_pairs

  !> The halo takes its owners' values, the pair list is checked, and the density of the
  !> own particles is summed; then their h (or tensor volume) follows from it.
  subroutine density_pass(s, ierr, bins)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    logical, intent(in), optional :: bins
    logical, allocatable :: active(:)
    call refresh_and_check_pairs(s, ierr)
    if (ierr /= 0) return
    call timer_start(s%timers, PH_DENSITY)
    if (present(bins)) then
      if (bins) then              ! after the refresh: the halo copies' steps are current
        active = active_gas(s)
        call density_sum(s%cfg%box, s%gas, s%pairs, aniso(s), active)
        call smoothing_from_density(s, active)
        call timer_stop(s%timers, PH_DENSITY)
        return
      end if
    end if
    call density_sum(s%cfg%box, s%gas, s%pairs, aniso(s))
    call check_neighbours(s, .not. s%forces_ready, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) then
      call timer_stop(s%timers, PH_DENSITY)
      return
    end if
    call smoothing_from_density(s)
    if (aniso(s)) call check_pinned(s, ierr)
    call timer_stop(s%timers, PH_DENSITY)
  end subroutine density_pass

  !> ASPH: most of the gas at h_min or h_max is an error (asph_checks' check_clamps).
  !> Collective.
  subroutine check_pinned(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: i, mine, total, e
    mine = 0
    do i = 1, s%gas%n
      if (is_pinned(s, i)) mine = mine + 1
    end do
    total = mine
    if (s%dom%nranks > 1) call MPI_Allreduce(mine, total, 1, MPI_INTEGER, MPI_SUM, s%dom%comm, e)
    call check_clamps(s, total, .not. s%forces_ready, ierr)
    if (s%dom%nranks > 1 .and. ierr /= 0 .and. mine == 0) ierr = 0   ! a rank that holds one names it
    call agree_on_error(s%dom, ierr)
  end subroutine check_pinned

  !> ASPH's limits once resolved from the box (input errors, before any step): h_min
  !> below h_max, and h_max at least the smoothing length of the mean density,
  !> h_factor (V/N)^(1/D); below it every kernel would be pinned at h_max.
  subroutine check_asph_limits(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    real(dp) :: h_mean
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%asph%h_min > s%cfg%asph%h_max) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', s%cfg%asph%h_min, &
        ' exceeds h_max = ', s%cfg%asph%h_max, ' (h_max = 0: the smallest box side / 8)'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    h_mean = s%cfg%smoothing%h_factor*(box_volume(s%cfg%box)/max(1, s%n_gas_total))**(1.0_dp/s%cfg%ndim)
    if (s%cfg%asph%h_max < h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_max = ', s%cfg%asph%h_max, &
        ' is below the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_max'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    if (s%cfg%asph%h_min > h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', s%cfg%asph%h_min, &
        ' exceeds the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_min'
      call raise_error(ERR_INPUT, trim(text), ierr)
    end if
  end subroutine check_asph_limits

  !> The halo takes its owners' values (densities, tensors, switches), the pair list is
  !> checked, and the forces of the own particles are summed.
  subroutine force_pass(s, dt, ierr, bins)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    logical, intent(in), optional :: bins
    type(force_options_t) :: opt
    integer :: n, i
    logical :: by_bins
    by_bins = .false.
    if (present(bins)) by_bins = bins
    call refresh_and_check_pairs(s, ierr)
    if (ierr /= 0) return
    call timer_start(s%timers, PH_FORCES)
    n = s%gas%n
    if (any(.not. (s%gas%uf(1:n) > 0.0_dp))) call report_bad_energy(s, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) then
      call timer_stop(s%timers, PH_FORCES)
      return
    end if
    call equation_of_state(s%cfg%hydro, s%gas%rho, s%gas%uf, s%gas%pres, s%gas%cs)
    opt%aniso = aniso(s)
    opt%viscous = s%cfg%phys%viscosity /= 'none'
    opt%switched = switched(s)
    opt%heat_switched = opt%switched .and. s%cfg%visc%heating == 'switched'
    opt%balsara = s%cfg%visc%balsara .and. opt%viscous
    opt%gradient = needs_gradient(s)
    opt%moments = allocated(s%gas%psi)
    if (opt%switched) opt%dt_cross = max(dt, s%dt)
    if (opt%switched .and. by_bins) then      ! each particle's own step (own and halo copies)
      allocate(opt%dt_own(size(s%gas%m)))
      do i = 1, size(s%gas%m)
        opt%dt_own(i) = w_at(s%tl, real(s%gas%ti_end(i), dp)) - w_at(s%tl, real(s%gas%ti_beg(i), dp))
      end do
    end if
    if (expanding(s)) opt%hubble = s%hubble_tau
    if (opt%moments) s%gas%psi = 0.0_dp
    if (by_bins) then
      if (opt%moments) then
        call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, s%gas%psi, active=active_gas(s))
      else
        call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, active=active_gas(s))
      end if
    else if (opt%moments) then
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, s%gas%psi)
    else
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc)
    end if
    call timer_stop(s%timers, PH_FORCES)
  end subroutine force_pass

  !> After a density sum: SPH h from the density rule; ASPH the tensor's volume from the
  !> density (and the optional ideal-H nudge), the limits, and the derived shapes.
  subroutine smoothing_from_density(s, active)
    type(state_t), intent(inout) :: s
    logical, intent(in), optional :: active(:)
    integer :: i, n
    real(dp), allocatable :: h_new(:)
    if (.not. aniso(s)) then
      n = s%gas%n
      if (present(active)) then   ! the active particles only; the others keep the carried h
        h_new = s%gas%h(1:n)
        call h_from_density(s%cfg%smoothing, s%cfg%ndim, s%gas%m(1:n), s%gas%rho(1:n), s%rho_bar_gas, h_new)
        where (active(1:n)) s%gas%h(1:n) = h_new
        return
      end if
      call h_from_density(s%cfg%smoothing, s%cfg%ndim, s%gas%m(1:n), s%gas%rho(1:n), s%rho_bar_gas, s%gas%h(1:n))
      return
    end if
    do i = 1, s%gas%n
      if (present(active)) then
        if (.not. active(i)) cycle
      end if
      if (allocated(s%gas%psi)) call ideal_h_blend(s%cfg%asph, s%cfg%ndim, s%gas%psi(:, :, i), s%gas%metric(:, :, i))
      call impose_volume_and_limits(s%cfg%asph, s%cfg%ndim, s%cfg%smoothing%h_factor, s%gas%m(i), s%gas%rho(i), &
                                    s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), s%gas%h_hi(i), &
                                    s%gas%h(i))
    end do
  end subroutine smoothing_from_density

  !> G = M^(1/2), the shortest/longest principal lengths, and h = their geometric mean.
  subroutine update_shapes(s)
    type(state_t), intent(inout) :: s
    integer :: i
    do i = 1, s%gas%n
      call derive_shape(s%cfg%ndim, s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), s%gas%h_hi(i), &
                        s%gas%h(i))
    end do
  end subroutine update_shapes

  !> Paper I's switch (PHYSICS.md §4.1): on while the kernel would invert within the
  !> horizon, or a pair would cross within a step; held for switch_hold steps.
  !> Time bins (`bins`): the active particles only; the hold counts their own steps.
  subroutine update_switch(s, bins)
    type(state_t), intent(inout) :: s
    logical, intent(in), optional :: bins
    integer :: i
    real(dp) :: horizon
    logical :: by_bins
    by_bins = .false.
    if (present(bins)) by_bins = bins
    horizon = s%cfg%visc%switch_horizon*switch_reference_time(s)
    do i = 1, s%gas%n
      if (by_bins) then
        if (s%gas%ti_end(i) /= s%tl%ti) cycle
      end if
      if (inverts_within(s%cfg%ndim, s%gas%sigma(:, :, i), horizon) .or. s%gas%approach(i) > 0.0_dp) then
        s%gas%visc_hold(i) = s%cfg%visc%switch_hold
        s%gas%visc_on(i) = 1.0_dp
      else if (s%gas%visc_hold(i) > 0) then
        s%gas%visc_hold(i) = s%gas%visc_hold(i) - 1
        s%gas%visc_on(i) = 1.0_dp
      else
        s%gas%visc_on(i) = 0.0_dp
      end if
    end do
  end subroutine update_switch

  !> t_ref of the switch's horizon: with expansion the Hubble time 1/(d ln a / d tau);
  !> in a static box switch_time if given, else 10 t_end, so that at the default
  !> switch_horizon = 0.1 a kernel fires when it would invert within the run's duration.
  real(dp) function switch_reference_time(s) result(t_ref)
    type(state_t), intent(in) :: s
    if (expanding(s)) then          ! the Hubble time in tau units (PHYSICS.md §4.1)
      t_ref = 1.0_dp/s%hubble_tau
      return
    end if
    t_ref = s%cfg%visc%switch_time
    if (t_ref <= 0.0_dp) t_ref = 10.0_dp*s%cfg%time%t_end
  end function switch_reference_time

  logical function aniso(s)
    type(state_t), intent(in) :: s
    aniso = s%cfg%phys%hydro == 'asph'
  end function aniso

  logical function switched(s)
    type(state_t), intent(in) :: s
    switched = s%cfg%phys%viscosity == 'shock_tracking'
  end function switched

  logical function needs_gradient(s)
    type(state_t), intent(in) :: s
    needs_gradient = aniso(s) .or. switched(s) .or. (s%cfg%visc%balsara .and. s%cfg%phys%viscosity /= 'none')
  end function needs_gradient

  subroutine report_bad_energy(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    integer :: i
    character(len=msg_len) :: text
    do i = 1, s%gas%n
      if (.not. (s%gas%uf(i) > 0.0_dp)) exit
    end do
    write(text, '(a,i0,a,es12.4e3,a)') ': gas particle id ', &
      s%gas%id(i), ': predicted internal energy u = ', s%gas%uf(i), ' is not positive (timestep too long?)'
    call state_error(s, step_context(s, .true.)//trim(text), s%gas%id(i), 'predicted internal energy', ierr, .true.)
  end subroutine report_bad_energy

  !> The smallest step allowed on the way to t_target: dt_min_fraction of the output
  !> interval that ends there (from the previous output time, or the start: 0, or a_start
  !> with expansion), in the integration variable (t, or tau).  0: no floor.
  real(dp) function dt_floor(s, t_target) result(floor)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: t_target
    real(dp) :: t_prev
    integer :: k
    t_prev = 0.0_dp
    if (expanding(s)) t_prev = s%cfg%time%a_start
    do k = 1, size(s%cfg%time%outputs)
      if (s%cfg%time%outputs(k) >= 0.0_dp .and. s%cfg%time%outputs(k) < t_target*(1.0_dp - 1e-12_dp)) &
        t_prev = max(t_prev, s%cfg%time%outputs(k))
    end do
    t_prev = min(t_prev, s%t)
    if (expanding(s)) then
      floor = s%cfg%time%dt_min_fraction*(eds_tau(t_target) - eds_tau(t_prev))
    else
      floor = s%cfg%time%dt_min_fraction*(t_target - t_prev)
    end if
  end function dt_floor

  !> The global step: the smallest step any particle's criteria allow (gas_timestep,
  !> dm_timestep; PHYSICS.md §1.5), the same on every rank.  s%dt_criterion and
  !> s%dt_particle record what set it (on every rank: the rank with the smallest step
  !> names it).  Collective.
  real(dp) function compute_timestep(s) result(dt)
    type(state_t), intent(inout) :: s
    integer :: i, crit, crit_i, who, e
    real(dp) :: dt_i, pair(2), best(2)
    integer(i8) :: id
    call timer_start(s%timers, PH_TIMESTEP)
    dt = huge(1.0_dp)
    crit = 0
    who = 0
    do i = 1, s%gas%n
      dt_i = gas_timestep(s, i, crit_i)
      if (dt_i < dt) then
        dt = dt_i
        crit = crit_i
        who = i
      end if
    end do
    do i = 1, s%dm%n
      dt_i = dm_timestep(s, i, crit_i)
      if (dt_i < dt) then
        dt = dt_i
        crit = crit_i
        who = -i
      end if
    end do
    id = -1
    if (who > 0) id = s%gas%id(who)
    if (who < 0) id = s%dm%id(-who)
    if (s%dom%nranks > 1) then
      pair = [dt, real(s%dom%rank, dp)]
      call MPI_Allreduce(pair, best, 1, MPI_2DOUBLE_PRECISION, MPI_MINLOC, s%dom%comm, e)
      dt = best(1)
      call MPI_Bcast(crit, 1, MPI_INTEGER, nint(best(2)), s%dom%comm, e)
      call MPI_Bcast(id, 1, MPI_INTEGER8, nint(best(2)), s%dom%comm, e)
    end if
    s%dt_criterion = ''
    if (crit > 0) s%dt_criterion = criterion_names(crit)
    s%dt_particle = id
    call timer_stop(s%timers, PH_TIMESTEP)
  end function compute_timestep

  !> The timestep criteria of gas particle i, all in one place (PHYSICS.md §1.5): the
  !> Courant step with the viscous signal speed, the force step, for ASPH the tensor-change
  !> step (no axis changes by more than ~C_H per step), the expansion step
  !> Delta ln a <= dlna_max, and with reflecting walls the wall step: a particle moving
  !> toward the wall of an axis at speed v_n at distance d limits the step to
  !> cfl max(d, h)/v_n (the wall is a boundary no signal speed sees, and cold gas flowing
  !> into it must not cross the boundary layer in one step).  With expansion the step is
  !> in tau and the forces are |dp/dtau| = |A + a g~|.  The global step is the minimum of
  !> these over all particles, the time bins (timestep = 'bins') take each particle's own.
  !> crit: which criterion set the step (an index of criterion_names).
  real(dp) function gas_timestep(s, i, crit) result(dt_i)
    type(state_t), intent(in) :: s
    integer, intent(in) :: i
    integer, intent(out), optional :: crit
    real(dp) :: signal, amag, alpha, beta, h, rate, a, vn, dist
    integer :: d, c
    a = 1.0_dp
    if (expanding(s)) a = s%t
    alpha = 0.0_dp
    beta = 0.0_dp
    if (s%cfg%phys%viscosity /= 'none') then
      alpha = s%cfg%visc%alpha
      beta = s%cfg%visc%beta
    end if
    h = s%gas%h(i)
    if (aniso(s)) h = s%gas%h_lo(i)      ! the shortest axis sets the step
    signal = s%gas%cs(i) + 1.2_dp*(alpha*s%gas%cs(i) + beta*s%gas%mu_max(i))
    dt_i = huge(1.0_dp)
    c = 0
    call take(s%cfg%time%cfl*h/signal, C_COURANT)
    if (s%cfg%phys%gravity /= 'none') then
      amag = sqrt(sum((s%gas%acc(:, i) + a*s%gas%gacc(:, i))**2))
    else
      amag = sqrt(sum(s%gas%acc(:, i)**2))
    end if
    if (amag > 0.0_dp) call take(s%cfg%time%force_coeff*sqrt(h/amag), C_FORCE)
    if (aniso(s)) then
      rate = max_strain_rate(s%cfg%ndim, s%gas%sigma(:, :, i))
      if (rate > 0.0_dp) call take(s%cfg%asph%tensor_coeff/rate, C_TENSOR)
    end if
    if (.not. s%cfg%box%periodic) then
      do d = 1, s%cfg%ndim              ! the wall it moves toward: x = 0 or x = L
        vn = abs(s%gas%v(d, i))
        dist = merge(s%gas%x(d, i), s%cfg%box%size(d) - s%gas%x(d, i), s%gas%v(d, i) < 0.0_dp)
        if (vn > 0.0_dp) call take(s%cfg%time%cfl*max(dist, h)/vn, C_WALL)
      end do
    end if
    if (expanding(s)) call take(s%cfg%cosmo%dlna_max/s%hubble_tau, C_EXPANSION)
    if (present(crit)) crit = c
  contains
    subroutine take(dt_c, which)
      real(dp), intent(in) :: dt_c
      integer, intent(in) :: which
      if (dt_c < dt_i) then
        dt_i = dt_c
        c = which
      end if
    end subroutine take
  end function gas_timestep

  !> The criteria of dark-matter particle i: the force step with the PM cell size (or the
  !> mean sheet spacing) and the expansion step (PHYSICS.md §1.5).
  real(dp) function dm_timestep(s, i, crit) result(dt_i)
    type(state_t), intent(in) :: s
    integer, intent(in) :: i
    integer, intent(out), optional :: crit
    real(dp) :: amag, a, dt_c
    integer :: c
    dt_i = huge(1.0_dp)
    c = 0
    a = 1.0_dp
    if (expanding(s)) a = s%t
    if (s%cfg%phys%gravity /= 'none') then
      amag = a*sqrt(sum(s%dm%acc(:, i)**2))
      if (amag > 0.0_dp) then
        dt_i = s%cfg%time%force_coeff*sqrt(s%grav%cell/amag)
        c = C_DM_FORCE
      end if
    end if
    if (expanding(s)) then
      dt_c = s%cfg%cosmo%dlna_max/s%hubble_tau
      if (dt_c < dt_i) then
        dt_i = dt_c
        c = C_EXPANSION
      end if
    end if
    if (present(crit)) crit = c
  end function dm_timestep
end module asph_integrator
