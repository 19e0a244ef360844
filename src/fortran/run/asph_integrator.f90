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
  use asph_state, only: state_t, run_field_needs
  use asph_box, only: wrap_or_reflect, box_volume
  use asph_kernel, only: eta_max
  use asph_neighbours, only: max_displacement2, count_reuse, active_pairs, widen_failing, test_still_valid
  use asph_hydro, only: density_sum, force_sum, equation_of_state, force_options_t
  use asph_flavour, only: flavour_check_limits, flavour_start, flavour_clamps, flavour_needs_gradient, &
                          flavour_predict_smoothing, flavour_update_smoothing, flavour_timestep, flavour_support, &
                          flavour_pairs_complete, flavour_build_pairs, flavour_shortest, flavour_rebuild_rows
  use asph_viscosity, only: inverts_within, crossing_window
  use asph_particles, only: allocate_gas_fields, allocate_dm_fields, N_NEEDS, NEED_DIVV
  use asph_domain, only: min_across, max_across, all_across, agree_on_error, set_slabs, sum_across, &
                         range_across, min_with_facts
  use asph_exchange, only: migrate_gas, migrate_dm, build_halo, refresh_halo, keep_owned_gas, keep_owned_dm, &
                           dm_outside_slab, refresh_halo_ints
  use asph_checks, only: check_gas, check_dm, check_neighbours, check_clamps, is_pinned, step_context, &
                         state_error, check_pace, check_dt_floor, check_sampling
  use asph_timers, only: timer_start, timer_stop, PH_NEIGHBOURS, PH_DENSITY, PH_FORCES, &
                         PH_INTEGRATE, PH_CHECKS, PH_TIMESTEP, PH_SMOOTHING, PH_GRAVITY
  use asph_cosmology, only: eds_tau, eds_a, eds_kick, eds_hubble_tau
  use asph_gravity, only: gravity_start, gravity_accelerations, gravity_mesh_layout
  use asph_timebins, only: timeline_open, bin_ticks, w_at, bin_for_step, sync_bin, max_neighbour_bin
  implicit none
  private
  public :: start_run, resume_run, evolve, compute_timestep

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
      fresh_tensors = .not. allocated(s%gas%metric)     ! no tensors given with the particles
      call allocate_gas_fields(s%gas, s%cfg%ndim, run_field_needs(s%cfg, .false.))
      call flavour_check_limits(flavour(s), s%cfg%box, s%cfg%smoothing, s%cfg%asph, s%n_gas_total, ierr)
      if (ierr /= 0) return
      call flavour_start(flavour(s), s%cfg%ndim, fresh_tensors, s%gas)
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
    call run_slabs(s)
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

  !> The slabs of the run and the cells of the particles' order (share_out).
  subroutine run_slabs(s)
    type(state_t), intent(inout) :: s
    integer :: nd, cells
    integer, allocatable :: planes(:)
    nd = s%cfg%ndim
    call gravity_mesh_layout(s%grav, cells, planes)
    if (allocated(planes)) then
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic, planes, cells)
    else
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic)
    end if
    if (cells > 0) then
      s%order_cells = cells
    else
      s%order_cells = max(1, nint(real(max(1, s%n_gas_total + s%n_dm_total), dp)**(1.0_dp/nd)))
    end if
  end subroutine run_slabs

  !> After a checkpoint was read into s (asph_checkpoint_io, docs/restart.md): what
  !> start_run sets up that a checkpoint does not hold, the PM mesh and plans, the slabs
  !> and ASPH's limits resolved from the box.  `same_layout` (the checkpoint's rank
  !> count): the particles, their order, the halo and the pair list stay as stored, so the
  !> run continues bit for bit; else every rank holds all particles, keeps its slab's and
  !> the pair list is rebuilt at the next step.  Collective.
  subroutine resume_run(s, same_layout, ierr)
    type(state_t), intent(inout) :: s
    logical, intent(in) :: same_layout
    integer, intent(out) :: ierr
    integer(i8) :: evaluations
    ierr = 0
    evaluations = s%grav%evaluations
    call start_gravity(s, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) return
    s%grav%evaluations = evaluations
    call flavour_check_limits(flavour(s), s%cfg%box, s%cfg%smoothing, s%cfg%asph, s%n_gas_total, ierr)
    if (ierr /= 0) return
    if (same_layout) then
      call run_slabs(s)
      s%shared_out = .true.
    else
      call share_out(s)
    end if
    s%forces_ready = .true.
  end subroutine resume_run

  !> The engine shares out what every rank loaded: the ranks must agree on it (a cheap
  !> fingerprint: the counts and the sums of masses and positions).
  subroutine check_same_particles_everywhere(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    real(dp) :: f(4), lo(4), hi(4)
    ierr = 0
    if (s%dom%nranks == 1) return
    f = 0.0_dp
    f(1) = s%gas%n
    f(2) = s%dm%n
    if (s%gas%n > 0) f(3) = sum(s%gas%m) + sum(s%gas%x)
    if (s%dm%n > 0) f(4) = sum(s%dm%m) + sum(s%dm%x)
    call range_across(s%dom, f, lo, hi)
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
    call check_pace(s, w_now(s), w_of_t(s, s%cfg%time%t_end))      ! warnings only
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
      call allocate_gas_fields(s%gas, s%cfg%ndim, run_field_needs(s%cfg, .true.))
      s%gas%ti_end = 0              ! all active at tick 0
      s%gas%ti_beg = 0
    end if
    if (allocated(s%dm%m)) then
      call allocate_dm_fields(s%dm, s%cfg%ndim, run_field_needs(s%cfg, .true.))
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
    integer(i8) :: ti_next, local, last, mid_last
    real(dp) :: w_old, w_new, fd, kh, kg, w_mid
    real(dp), allocatable :: gacc_kept(:, :), dmacc_kept(:, :)
    logical :: gravity, split
    real(dp) :: kg_lr
    integer :: i, n
    ierr = 0
    gravity = s%cfg%phys%gravitating
    split = long_range_split(s)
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
    s%dt_try = fd                     ! this tick (what an error during it reports)
    s%tl%ti = ti_next
    if (split) kg_lr = long_range_kick(s, w_new)
    if (has_gas(s)) then
      n = s%gas%n
      s%gas%x(:, 1:n) = s%gas%x(:, 1:n) + fd*s%gas%v(:, 1:n)
      call wrap_or_reflect(s%cfg%box, s%gas%x(:, 1:n), s%gas%v(:, 1:n))
      mid_last = -1                   ! (neighbours share their midpoints: factors computed once)
      do i = 1, n                     ! the state the forces see, from each particle's last kick
        if (s%gas%ti_beg(i) + s%gas%ti_end(i) /= mid_last) then
          mid_last = s%gas%ti_beg(i) + s%gas%ti_end(i)
          w_mid = w_at(s%tl, 0.5_dp*real(mid_last, dp))
          call kick_factors(s, w_mid, w_new, kh, kg)
        end if
        if (split) kg = kg_lr         ! g~ is kicked on the long-range step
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

    ! the long-range force of the present positions: on its own step (solved at its end,
    ! where every particle's step ends), or at every tick, kept by the active particles only
    if (split) then
      if (ti_next == s%grav%lr_end) call gravity_pass(s, ierr)
      if (ierr /= 0) return
    else if (gravity) then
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
      mid_last = -1
      do i = 1, s%gas%n
        if (s%gas%ti_end(i) /= ti_next) cycle
        if (s%gas%ti_beg(i) + s%gas%ti_end(i) /= mid_last) then
          mid_last = s%gas%ti_beg(i) + s%gas%ti_end(i)
          w_mid = w_at(s%tl, 0.5_dp*real(mid_last, dp))
          call kick_factors(s, w_mid, w_new, kh, kg)
        end if
        s%gas%v(:, i) = s%gas%v(:, i) + kh*s%gas%acc(:, i)
        if (gravity .and. .not. split) s%gas%v(:, i) = s%gas%v(:, i) + kg*s%gas%gacc(:, i)
        s%gas%u(i) = s%gas%u(i) + kh*s%gas%dudt(i)
        s%tl%gas_updates = s%tl%gas_updates + 1
      end do
    end if
    if (allocated(s%dm%m)) then
      last = -1
      do i = 1, s%dm%n
        if (s%dm%ti_end(i) /= ti_next) cycle
        if (s%dm%ti_beg(i) /= last) then    ! the factors once per distinct step (one on the long-range step)
          last = s%dm%ti_beg(i)
          w_mid = w_at(s%tl, 0.5_dp*real(s%dm%ti_beg(i) + s%dm%ti_end(i), dp))
          call kick_factors(s, w_mid, w_new, kh, kg)
        end if
        s%dm%v(:, i) = s%dm%v(:, i) + kg*s%dm%acc(:, i)
        s%tl%dm_updates = s%tl%dm_updates + 1
      end do
    end if
    if (split .and. has_gas(s) .and. ti_next == s%grav%lr_end) &     ! the long-range closing half kick
      s%gas%v(:, 1:s%gas%n) = s%gas%v(:, 1:s%gas%n) + kg_lr*s%gas%gacc(:, 1:s%gas%n)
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
    call new_steps(s, ierr, s%tl%syncs - 1)   ! the force pass's active set (syncs has moved on)
  end subroutine bins_step

  !> The particles whose step ended at the present tick take a new one: the bin of their
  !> own criteria (gas_timestep, dm_timestep), no coarser than the tick allows (a larger
  !> step only where its grid meets the present tick), and for gas the limiter: no bin more
  !> than 2 coarser than a kernel neighbour's (dt ratio <= 4).  An inactive gas particle
  !> whose active neighbour now has a bin more than 2 finer is woken (Saitoh & Makino 2009):
  !> its step ends at that neighbour's next step, and its opening half kick is corrected to
  !> the shortened step (Durier & Dalla Vecchia 2012), so that it has received exactly
  !> K(t_begin, t_mid') when its new midpoint t_mid' is reached.  Then the opening half
  !> kick of the new steps.  `key` (after a tick's forces): the force pass's key of the
  !> active pairs, whose active set this is.  Collective.
  subroutine new_steps(s, ierr, key)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer(i8), intent(in), optional :: key
    integer :: i, n, kb, nsub
    integer(i8) :: ti, t_wake
    integer, allocatable :: kmax(:), sub(:)
    logical, allocatable :: active(:), all_gas(:)
    real(dp), allocatable :: reach(:)
    real(dp) :: w, w_mid, w_beg, kh, kg, kh_old, kg_old, w_mid_old, dt_i, floor, dt_least
    logical :: gravity
    integer :: crit, crit_least, lr_floor
    integer(i8) :: id_least
    ierr = 0
    call timer_start(s%timers, PH_TIMESTEP)
    ti = s%tl%ti
    w = w_at(s%tl, real(ti, dp))
    floor = bins_dt_floor(s)
    lr_floor = 0                       ! no gas step longer than the long-range step
    if (long_range_split(s)) then
      if (ti == 0 .or. ti == s%grav%lr_end) call long_range_step(s, ierr)   ! everyone is synchronised
      if (ierr /= 0) then
        call timer_stop(s%timers, PH_TIMESTEP)
        return
      end if
      lr_floor = s%grav%lr_bin
    end if
    gravity = s%cfg%phys%gravitating .and. .not. long_range_split(s)   ! g~ kicked on the gas's own steps
    if (has_gas(s)) then
      n = s%gas%n
      active = s%gas%ti_end == ti      ! own and halo copies (refreshed by the force pass)
      dt_least = huge(1.0_dp)
      crit_least = 1
      id_least = -1
      do i = 1, n
        if (.not. active(i)) cycle
        dt_i = gas_timestep(s, i, crit)
        if (dt_i < dt_least) then      ! what limited the shortest new step (error reports)
          dt_least = dt_i
          crit_least = max(1, crit)
          id_least = s%gas%id(i)
        end if
        call check_dt_floor(s, 'gas', s%gas%id(i), dt_i, criterion_names(max(1, crit)), floor, ierr)
        if (ierr /= 0) exit
        kb = bin_for_step(s%tl, dt_i)
        if (kb > s%tl%max_bins) then
          call report_too_deep(s, 'gas', s%gas%id(i), gas_timestep(s, i), ierr)
          exit
        end if
        s%gas%tbin(i) = max(kb, sync_bin(s%tl, ti), lr_floor)
      end do
      call agree_on_error(s%dom, ierr)
      if (ierr /= 0) then
        call timer_stop(s%timers, PH_TIMESTEP)
        return
      end if
      call min_with_facts(s%dom, dt_least, crit_least, id_least)
      if (id_least >= 0) then
        s%dt_criterion = criterion_names(crit_least)
        s%dt_particle = id_least
      end if
      ! the limiter: the neighbours' present bins (the active ones' new ones)
      if (.not. s%cfg%time%bin_limiter) then
        call open_steps(s, active, w, gravity)
        call timer_stop(s%timers, PH_TIMESTEP)
        call new_dm_steps(s, ierr)
        return
      end if
      reach = eta_max*flavour_support(flavour(s), s%gas)
      allocate(kmax(size(s%gas%m)), all_gas(size(s%gas%m)))
      all_gas = .true.
      call refresh_halo_ints(s%dom, n, s%halo, s%gas%tbin)
      call active_pairs(s%pairs, active, sub, nsub, key)     ! both passes visit these pairs only
      call max_neighbour_bin(s%cfg%box, s%gas%x, reach, s%pairs, s%gas%tbin, active, all_gas, kmax, sub(1:nsub))
      do i = 1, n
        if (active(i)) s%gas%tbin(i) = min(s%tl%max_bins, max(s%gas%tbin(i), kmax(i) - 2))
      end do
      ! wake-up: an inactive particle with an active neighbour more than 2 bins finer
      call refresh_halo_ints(s%dom, n, s%halo, s%gas%tbin)
      call max_neighbour_bin(s%cfg%box, s%gas%x, reach, s%pairs, s%gas%tbin, active, active, kmax, sub(1:nsub))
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

  !> Bins with gravity and `&time long_range = 'step'`: the long-range force (the PM, or the
  !> 1D sheets) is solved and kicked on a step of its own (GADGET-2, Springel 2005 §4), not at
  !> every tick: docs/timebins.md.
  logical function long_range_split(s)
    type(state_t), intent(in) :: s
    long_range_split = s%cfg%phys%gravitating .and. s%cfg%time%long_range == 'step'
  end function long_range_split

  !> The gravity kick factor from the long-range step's midpoint to w (PHYSICS.md §1.4).
  real(dp) function long_range_kick(s, w) result(kg)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: w
    real(dp) :: kh
    call kick_factors(s, w_at(s%tl, 0.5_dp*real(s%grav%lr_beg + s%grav%lr_end, dp)), w, kh, kg)
  end function long_range_kick

  !> A new long-range step at the present tick (where every particle is synchronised): the
  !> finest over all particles of the gravity criteria, C_f sqrt(Delta_PM/(a |g~|)) (the dark
  !> matter's force criterion, PHYSICS.md §1.5, for gas and dark matter alike) and the
  !> expansion's Delta ln a <= dlna_max, no coarser than the tick allows; then the opening
  !> half kick of g~ for all gas (the dark matter's step is this one: new_dm_steps kicks it).
  !> The gas bins are kept no coarser than it, so its ends are ends of every particle's step.
  !> Collective; a function of the particles alone.
  subroutine long_range_step(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    real(dp) :: dt, a, amag, w, kh, kg
    integer :: i, kb
    integer(i8) :: ti
    ierr = 0
    ti = s%tl%ti
    a = 1.0_dp
    if (expanding(s)) a = s%t
    dt = huge(1.0_dp)
    if (expanding(s)) dt = s%cfg%cosmo%dlna_max/s%hubble_tau
    if (has_gas(s)) then
      do i = 1, s%gas%n
        amag = a*sqrt(sum(s%gas%gacc(:, i)**2))
        if (amag > 0.0_dp) dt = min(dt, s%cfg%time%force_coeff*sqrt(s%grav%cell/amag))
      end do
    end if
    do i = 1, s%dm%n
      dt = min(dt, dm_timestep(s, i))
    end do
    dt = min_across(s%dom, dt)
    kb = bin_for_step(s%tl, dt)
    if (kb > s%tl%max_bins) then
      call report_too_deep(s, 'long-range (gravity)', -1_i8, dt, ierr)
      return
    end if
    s%grav%lr_bin = max(kb, sync_bin(s%tl, ti))
    s%grav%lr_beg = ti
    s%grav%lr_end = ti + bin_ticks(s%tl, s%grav%lr_bin)
    if (.not. has_gas(s)) return
    w = w_at(s%tl, real(ti, dp))
    call kick_factors(s, w, w_at(s%tl, 0.5_dp*real(s%grav%lr_beg + s%grav%lr_end, dp)), kh, kg)
    s%gas%v(:, 1:s%gas%n) = s%gas%v(:, 1:s%gas%n) + kg*s%gas%gacc(:, 1:s%gas%n)
  end subroutine long_range_step

  !> The dark matter whose step ended takes a new one: its own criteria (force and
  !> expansion), no coarser than the tick allows; no limiter (collisionless).  Collective.
  subroutine new_dm_steps(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(inout) :: ierr
    integer :: i, kb, crit
    integer(i8) :: ti, last
    real(dp) :: w, w_mid, kh, kg, dt_i, floor
    logical :: split
    if (ierr /= 0 .or. .not. allocated(s%dm%m)) return
    call timer_start(s%timers, PH_TIMESTEP)
    split = long_range_split(s)
    last = -1
    ti = s%tl%ti
    w = w_at(s%tl, real(ti, dp))
    floor = bins_dt_floor(s)          ! once, not per particle (it walks the output times)
    if (allocated(s%dm%m)) then
      do i = 1, s%dm%n
        if (s%dm%ti_end(i) /= ti) cycle
        dt_i = dm_timestep(s, i, crit)
        call check_dt_floor(s, 'dark-matter', s%dm%id(i), dt_i, criterion_names(max(1, crit)), floor, ierr)
        if (ierr /= 0) exit
        if (split) then              ! only g~ acts: the long-range step (whose criteria include this one)
          s%dm%tbin(i) = s%grav%lr_bin
        else
          kb = bin_for_step(s%tl, dt_i)
          if (kb > s%tl%max_bins) then
            call report_too_deep(s, 'dark-matter', s%dm%id(i), dm_timestep(s, i), ierr)
            exit
          end if
          s%dm%tbin(i) = max(kb, sync_bin(s%tl, ti))
        end if
        s%dm%ti_beg(i) = ti
        s%dm%ti_end(i) = ti + bin_ticks(s%tl, s%dm%tbin(i))
        if (s%dm%ti_end(i) /= last) then     ! the factors once per distinct step
          last = s%dm%ti_end(i)
          w_mid = w_at(s%tl, 0.5_dp*real(ti + s%dm%ti_end(i), dp))
          call kick_factors(s, w, w_mid, kh, kg)
        end if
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
    gravity = s%cfg%phys%gravitating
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
    if (.not. s%cfg%phys%gravitating) return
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
    if (s%cfg%phys%gas .and. s%gas%n == 0) then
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
    call start_gravity(s, ierr)
  end subroutine start_gravity_and_expansion

  !> With gravity, the PM mesh and plans (or the sheets' length scale) for all particles
  !> of the run (start_run, resume_run).
  subroutine start_gravity(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    ierr = 0
    if (.not. s%cfg%phys%gravitating) return
    call timer_start(s%timers, PH_GRAVITY)
    call gravity_start(s%grav, s%cfg%pm, s%cfg%ndim, s%cfg%box%size(1), s%dom, ierr, &
                       s%cfg%phys%sheets, s%n_gas_total + s%n_dm_total)
    call timer_stop(s%timers, PH_GRAVITY)
  end subroutine start_gravity

  logical function expanding(s)
    type(state_t), intent(in) :: s
    expanding = s%cfg%phys%expanding
  end function expanding

  logical function has_gas(s)
    type(state_t), intent(in) :: s
    has_gas = s%cfg%phys%gas
  end function has_gas

  !> A pair list complete for kernel radii 3h: reused while it still is (on every rank:
  !> the test bounds the closing of a pair by the relative displacements around each
  !> particle, pairs_still_complete's `local`), else rebuilt with radii 3h (1 + skin): on
  !> one rank only the failing particles' rows where they are at most half (rebuild_rows),
  !> otherwise in full: the particles migrate to their slabs, the halo is rebuilt for these
  !> radii, and the pairs are listed.  Collective.  The partial rebuild changes the order
  !> of the pairs, and so the sums, by round-off only.
  !> Time bins: `key` (the count of ticks: the positions) and `active` (the particles whose
  !> pairs are summed): only the particles those pairs need are tested, and a second test
  !> at the same positions and list (the force pass) retests only the active ones, whose
  !> kernels alone changed, with the d2max of the first (pairs_still_complete); every rank
  !> agrees whether it can.
  subroutine ensure_pairs(s, ierr, key, active)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer(i8), intent(in), optional :: key
    logical, intent(in), optional :: active(:)
    real(dp) :: d2max, eta_cut
    real(dp), allocatable :: radius(:)
    logical, allocatable :: fail(:)
    real(dp), allocatable :: shift(:, :)
    logical :: ok, per_particle, done, retest
    ierr = 0
    call timer_start(s%timers, PH_NEIGHBOURS)
    retest = .false.
    if (present(key) .and. present(active)) retest = all_across(s%dom, test_still_valid(s%pairs, key))
    if (retest) then
      d2max = s%pairs%test_d2max     ! the same positions: the same largest displacement
    else
      d2max = max_across(s%dom, max_displacement2(s%cfg%box, s%gas%x, s%pairs))
    end if
    ! one rank: each particle is tested, and only the failing ones are re-searched (under
    ! MPI the halo is built with the list: the whole rebuild)
    per_particle = s%dom%nranks == 1
    ! pairs_test takes the sharper, local test for both timesteps: with the global step's
    ! 2 d_max alone the bulk infall of a pancake rebuilt the list at 7804 of 7814 steps
    ! (docs/timebins.md)
    ok = pairs_test(d2max)
    if (all_across(s%dom, ok)) then
      call count_reuse(s%pairs)
      call timer_stop(s%timers, PH_NEIGHBOURS)
      return
    end if
    eta_cut = eta_max*(1.0_dp + s%cfg%neighbours%skin)
    if (per_particle) per_particle = count(fail) <= size(fail)/2
    if (per_particle) then
      call widen_failing(s%cfg%box, s%gas%x, eta_max*flavour_support(flavour(s), s%gas), &
                         (eta_cut - eta_max)*flavour_shortest(flavour(s), s%gas), s%pairs, d2max, fail, shift)
      if (count(fail) <= size(fail)/2) then
        call flavour_rebuild_rows(flavour(s), s%cfg%box, s%gas, eta_cut, s%pairs, fail, shift, done)
        if (done) then             ! the re-searched particles pass now, unless a neighbour's
          per_particle = .false.   ! displacement still fails them: then the full build
          if (pairs_test(max_displacement2(s%cfg%box, s%gas%x, s%pairs))) then
            call count_reuse(s%pairs)
            call timer_stop(s%timers, PH_NEIGHBOURS)
            return
          end if
        end if
      end if
    end if
    if (s%dom%nranks > 1 .or. s%cfg%time%timestep /= 'bins') &
      call migrate_gas(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%gas)
    radius = eta_cut*flavour_support(flavour(s), s%gas)
    call build_halo(s%dom, s%cfg%ndim, radius(1:s%gas%n), s%gas, s%halo)
    call flavour_build_pairs(flavour(s), s%cfg%box, s%gas, eta_cut, s%pairs, ierr)
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_NEIGHBOURS)
  contains
    !> The completeness test for displacement d2 (fail: per particle, when per_particle).
    logical function pairs_test(d2) result(complete)
      real(dp), intent(in) :: d2
      if (per_particle) then
        complete = flavour_pairs_complete(flavour(s), s%cfg%box, s%cfg%neighbours, s%gas, eta_max, s%pairs, d2, &
                                          .true., fail, key=key, active=active)
      else
        complete = flavour_pairs_complete(flavour(s), s%cfg%box, s%cfg%neighbours, s%gas, eta_max, s%pairs, d2, &
                                          .true., key=key, active=active)
      end if
    end function pairs_test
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
    integer :: n
    logical :: by_bins
    ierr = 0
    n = s%gas%n
    by_bins = .false.
    if (present(bins)) by_bins = bins
    if (dt > 0.0_dp) then
      call timer_start(s%timers, PH_SMOOTHING)
      call flavour_predict_smoothing(flavour(s), s%cfg%ndim, s%cfg%smoothing, s%cfg%asph, dt, s%gas)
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
  !> Time bins (`bins`): the test is keyed by the tick, and the force pass, at the density
  !> pass's positions, retests only the active particles, whose kernels alone it changed.
  subroutine refresh_and_check_pairs(s, ierr, bins)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    logical, intent(in) :: bins
    call timer_start(s%timers, PH_NEIGHBOURS)
    call refresh_halo(s%dom, s%cfg%ndim, s%gas, s%halo)
    call timer_stop(s%timers, PH_NEIGHBOURS)
    if (bins) then
      call ensure_pairs(s, ierr, s%tl%syncs, active_gas(s))
    else
      call ensure_pairs(s, ierr)
    end if
  end subroutine refresh_and_check_pairs

  !> The halo takes its owners' values, the pair list is checked, and the density of the
  !> own particles is summed; then their h (or tensor volume) follows from it.
  subroutine density_pass(s, ierr, bins)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    logical, intent(in), optional :: bins
    logical, allocatable :: active(:)
    integer, allocatable :: sub(:)
    integer :: nsub
    logical :: by_bins
    by_bins = .false.
    if (present(bins)) by_bins = bins
    call refresh_and_check_pairs(s, ierr, by_bins)
    if (ierr /= 0) return
    if (s%forces_ready) call check_sampling(s, s%pairs%i, s%pairs%j, s%pairs%n)   ! a warning only
    call timer_start(s%timers, PH_DENSITY)
    if (by_bins) then             ! after the refresh: the halo copies' steps are current
      active = active_gas(s)
      call active_pairs(s%pairs, active, sub, nsub, s%tl%syncs)
      call density_sum(s%cfg%box, s%gas, s%pairs, flavour(s), active, sub(1:nsub))
    else
      call density_sum(s%cfg%box, s%gas, s%pairs, flavour(s))
    end if
    ! the always-on checks, with time bins too (the inactive particles' densities and
    ! kernels are their predicted ones): an isolated particle, kernels pinned at a clamp
    call check_neighbours(s, .not. s%forces_ready, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) then
      call timer_stop(s%timers, PH_DENSITY)
      return
    end if
    if (by_bins) then
      call flavour_update_smoothing(flavour(s), s%cfg%ndim, s%cfg%smoothing, s%cfg%asph, s%rho_bar_gas, &
                                    s%gas, active)
    else
      call flavour_update_smoothing(flavour(s), s%cfg%ndim, s%cfg%smoothing, s%cfg%asph, s%rho_bar_gas, s%gas)
    end if
    if (flavour_clamps(flavour(s))) call check_pinned(s, ierr)
    call timer_stop(s%timers, PH_DENSITY)
  end subroutine density_pass

  !> ASPH: most of the gas at h_min or h_max is an error (asph_checks' check_clamps).
  !> Collective.
  subroutine check_pinned(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: i, mine, total
    mine = 0
    do i = 1, s%gas%n
      if (is_pinned(s, i)) mine = mine + 1
    end do
    total = sum_across(s%dom, mine)
    call check_clamps(s, total, .not. s%forces_ready, ierr)
    if (s%dom%nranks > 1 .and. ierr /= 0 .and. mine == 0) ierr = 0   ! a rank that holds one names it
    call agree_on_error(s%dom, ierr)
  end subroutine check_pinned

  !> The halo takes its owners' values (densities, tensors, switches), the pair list is
  !> checked, and the forces of the own particles are summed.
  subroutine force_pass(s, dt, ierr, bins)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    logical, intent(in), optional :: bins
    type(force_options_t) :: opt
    integer :: n, i, nsub
    integer, allocatable :: sub(:)
    logical, allocatable :: active(:)
    logical :: by_bins, needs(N_NEEDS)
    real(dp) :: horizon, own, h_c, dt_flavour
    by_bins = .false.
    if (present(bins)) by_bins = bins
    call refresh_and_check_pairs(s, ierr, by_bins)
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
    opt%flavour = flavour(s)
    opt%viscous = s%cfg%phys%viscous
    opt%switched = switched(s)
    opt%heat_switched = opt%switched .and. s%cfg%visc%heating == 'switched'
    opt%balsara = s%cfg%visc%balsara .and. opt%viscous
    opt%gradient = needs_gradient(s)
    opt%moments = allocated(s%gas%psi)
    needs = run_field_needs(s%cfg, .false.)
    opt%divv = needs(NEED_DIVV)
    if (opt%switched) opt%dt_cross = max(dt, s%dt)
    if (opt%switched .and. (by_bins .or. s%cfg%visc%switch_sound > 0.0_dp)) then
      ! each particle's window for the pair safety net (own and halo copies): its own step
      ! (bins), widened to its kernel's sound-crossing time within the horizon (§4.1)
      allocate(opt%dt_own(size(s%gas%m)))
      horizon = s%cfg%visc%switch_horizon*switch_reference_time(s)
      do i = 1, size(s%gas%m)
        own = 0.0_dp
        if (by_bins) own = w_at(s%tl, real(s%gas%ti_end(i), dp)) - w_at(s%tl, real(s%gas%ti_beg(i), dp))
        if (s%cfg%visc%switch_sound > 0.0_dp) then
          ! the Courant length h_c (ASPH: the shortest axis); its step limit is not needed
          call flavour_timestep(flavour(s), s%cfg%ndim, s%cfg%asph, s%gas, i, h_c, dt_flavour)
          own = crossing_window(own, h_c, s%gas%cs(i), s%cfg%visc%switch_sound, horizon)
        end if
        opt%dt_own(i) = own
      end do
    end if
    if (expanding(s)) opt%hubble = s%hubble_tau
    if (opt%moments) s%gas%psi = 0.0_dp
    if (by_bins) then
      active = active_gas(s)
      call active_pairs(s%pairs, active, sub, nsub, s%tl%syncs)   ! the density pass's, if the list is unchanged
      if (opt%moments) then
        call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, s%gas%psi, active=active, subset=sub(1:nsub))
      else
        call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, active=active, subset=sub(1:nsub))
      end if
    else if (opt%moments) then
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, s%gas%psi)
    else
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc)
    end if
    call timer_stop(s%timers, PH_FORCES)
  end subroutine force_pass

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

  !> The hydro flavour (asph_flavour selects on it): HYDRO_SPH or HYDRO_ASPH.
  integer function flavour(s)
    type(state_t), intent(in) :: s
    flavour = s%cfg%phys%hydro_kind
  end function flavour

  logical function switched(s)
    type(state_t), intent(in) :: s
    switched = s%cfg%phys%switched
  end function switched

  logical function needs_gradient(s)
    type(state_t), intent(in) :: s
    needs_gradient = flavour_needs_gradient(flavour(s)) .or. switched(s) .or. &
                     (s%cfg%visc%balsara .and. s%cfg%phys%viscous)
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

  !> Time bins: the floor of a particle's own step, dt_floor of the output interval that
  !> ends at the present block's end (t_target, or dt_max ahead of its start).
  real(dp) function bins_dt_floor(s) result(floor)
    type(state_t), intent(in) :: s
    real(dp) :: t_end_block
    t_end_block = s%tl%w0 + s%tl%dw
    if (expanding(s)) t_end_block = eds_a(t_end_block)
    floor = dt_floor(s, t_end_block)
  end function bins_dt_floor

  !> The global step: the smallest step any particle's criteria allow (gas_timestep,
  !> dm_timestep; PHYSICS.md §1.5), the same on every rank.  s%dt_criterion and
  !> s%dt_particle record what set it (on every rank: the rank with the smallest step
  !> names it).  Collective.
  real(dp) function compute_timestep(s) result(dt)
    type(state_t), intent(inout) :: s
    integer :: i, crit, crit_i, who
    real(dp) :: dt_i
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
    call min_with_facts(s%dom, dt, crit, id)
    s%dt_criterion = ''
    if (crit > 0) s%dt_criterion = criterion_names(crit)
    s%dt_particle = id
    call timer_stop(s%timers, PH_TIMESTEP)
  end function compute_timestep

  !> The timestep criteria of gas particle i, all in one place (PHYSICS.md §1.5): the
  !> Courant step with the viscous signal speed, the force step, the flavour's own step
  !> (asph_flavour's flavour_timestep: for ASPH the tensor-change step, no axis changes by
  !> more than ~C_H per step; its length h, ASPH's shortest axis), the expansion step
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
    real(dp) :: signal, amag, alpha, beta, h, dt_flavour, a, vn, dist
    integer :: d, c
    a = 1.0_dp
    if (expanding(s)) a = s%t
    alpha = 0.0_dp
    beta = 0.0_dp
    if (s%cfg%phys%viscous) then
      alpha = s%cfg%visc%alpha
      beta = s%cfg%visc%beta
    end if
    call flavour_timestep(flavour(s), s%cfg%ndim, s%cfg%asph, s%gas, i, h, dt_flavour)   ! h: ASPH's shortest axis
    if (s%cfg%phys%viscous) then         ! mu_max exists only with a viscosity
      signal = s%gas%cs(i) + 1.2_dp*(alpha*s%gas%cs(i) + beta*s%gas%mu_max(i))
    else
      signal = s%gas%cs(i) + 1.2_dp*(alpha*s%gas%cs(i))
    end if
    dt_i = huge(1.0_dp)
    c = 0
    call take(s%cfg%time%cfl*h/signal, C_COURANT)
    if (s%cfg%phys%gravitating) then
      amag = sqrt(sum((s%gas%acc(:, i) + a*s%gas%gacc(:, i))**2))
    else
      amag = sqrt(sum(s%gas%acc(:, i)**2))
    end if
    if (amag > 0.0_dp) call take(s%cfg%time%force_coeff*sqrt(h/amag), C_FORCE)
    if (dt_flavour < huge(1.0_dp)) call take(dt_flavour, C_TENSOR)   ! the flavour's own (ASPH: tensor change)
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
    if (s%cfg%phys%gravitating) then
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
