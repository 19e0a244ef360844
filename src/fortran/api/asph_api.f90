!> The f2py-facing layer: plain arrays, c_double/c_int arguments, an `ierr` on every
!> call that can fail (the message is read with `api_error_message`).  No physics here.
module asph_api
  use, intrinsic :: iso_c_binding, only: c_double, c_int
  implicit none
  private
  public :: api_init, api_load_gas, api_evolve, api_counts, api_get_gas, api_clock, &
            api_timers, api_phase_names, api_error_message, api_error_facts, api_write_resolved, api_pairs, &
            api_pair_list, api_last_active, &
            api_physics, api_release, api_kernel, api_find_pairs, api_find_pairs_aniso, &
            api_load_tensors, api_get_tensors, api_kernel_aniso, api_evolve_metric, api_inverts_within, &
            api_decomposition, api_bins, api_get_bins, api_next_warning, api_warning_counts, api_warning_summary, &
            api_field_count, api_field_info, api_get_fields

contains

  !> Read the resolved scene and attach to the communicator (mpi4py's comm.py2f()).
  subroutine api_init(fcomm, scene_path, ierr)
    use asph_session, only: sim
    use asph_state, only: state_t
    use asph_scene, only: read_scene
    use asph_domain, only: domain_init
    use asph_errors, only: clear_error
    integer(c_int), intent(in) :: fcomm
    character(len=*), intent(in) :: scene_path
    integer(c_int), intent(out) :: ierr
    integer :: e
    call clear_error()
    call api_release()
    call read_scene(scene_path, sim%cfg, e)
    if (e == 0) call domain_init(sim%dom, int(fcomm), e)
    if (e == 0 .and. sim%cfg%phys%expanding) sim%t = sim%cfg%time%a_start   ! times are scale factors
    ierr = e
  end subroutine api_init

  !> Hand the gas particles to the engine (copied).
  subroutine api_load_gas(ndim, n, x, v, m, u, h, ids, ierr)
    use asph_session, only: sim, session_unshare
    use asph_particles, only: allocate_gas
    use asph_errors, only: raise_error, ERR_INPUT
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), v(ndim, n), m(n), u(n), h(n)
    integer(8), intent(in) :: ids(n)
    integer(c_int), intent(out) :: ierr
    integer :: e
    ierr = 0
    if (ndim /= sim%cfg%ndim) then
      call raise_error(ERR_INPUT, 'gas positions have the wrong number of dimensions for the scene', e)
      ierr = e
      return
    end if
    if (n < 1) then
      call raise_error(ERR_INPUT, 'no gas particles', e)
      ierr = e
      return
    end if
    if (.not. sim%cfg%phys%gas) then
      call raise_error(ERR_INPUT, 'the scene has hydro = ''none'': no gas particles allowed', e)
      ierr = e
      return
    end if
    call session_unshare()        ! a started run: everything back on every rank first
    call allocate_gas(sim%gas, ndim, n)
    sim%gas%x = x
    sim%gas%v = v
    sim%gas%m = m
    sim%gas%u = u
    sim%gas%h = h
    sim%gas%id = ids
    sim%forces_ready = .false.
  end subroutine api_load_gas

  !> Advance toward t_target, at most max_steps steps; reached = 1 once there.
  subroutine api_evolve(t_target, max_steps, reached, ierr)
    use asph_session, only: sim
    use asph_integrator, only: evolve
    use asph_kinds, only: dp
    real(c_double), intent(in) :: t_target
    integer(c_int), intent(in) :: max_steps
    integer(c_int), intent(out) :: reached, ierr
    logical :: done
    integer :: e
    call evolve(sim, real(t_target, dp), int(max_steps), done, e)
    ierr = e
    reached = merge(1, 0, done)
  end subroutine api_evolve

  !> Particles on all ranks, and the scene's dimension.
  subroutine api_counts(ngas, ndm, ndim)
    use asph_session, only: sim, session_counts
    integer(c_int), intent(out) :: ngas, ndm, ndim
    integer :: ng, nd
    call session_counts(ng, nd)
    ngas = ng
    ndm = nd
    ndim = sim%cfg%ndim
  end subroutine api_counts

  !> Copy the gas state out (n and ndim from api_counts), every particle in the loaded
  !> order.  Collective once the run has started (every rank must call it).
  subroutine api_get_gas(ndim, n, x, v, m, u, h, rho, pres, dudt, visc_on, ids)
    use asph_session, only: session_gas
    use asph_particles, only: gas_t
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(out) :: x(ndim, n), v(ndim, n), m(n), u(n), h(n), rho(n), pres(n), &
                                   dudt(n), visc_on(n)
    integer(8), intent(out) :: ids(n)
    type(gas_t) :: g
    call session_gas(g)
    x = g%x(:, 1:n)
    v = g%v(:, 1:n)
    m = g%m(1:n)
    u = g%u(1:n)
    h = g%h(1:n)
    rho = g%rho(1:n)
    pres = g%pres(1:n)
    dudt = g%dudt(1:n)
    visc_on = 0.0_c_double           ! the switch exists only with shock tracking
    if (allocated(g%visc_on)) visc_on = g%visc_on(1:n)
    ids = g%id(1:n)
  end subroutine api_get_gas

  !> The rows of asph_particles' field tables: gas (part 0) and dark matter (part 1).
  subroutine api_field_count(ngas, ndm)
    use asph_particles, only: gas_fields, dm_fields
    integer(c_int), intent(out) :: ngas, ndm
    ngas = size(gas_fields)
    ndm = size(dm_fields)
  end subroutine api_field_count

  !> Row k (1-based) of a field table (part 0 gas, 1 dark matter): the component's name, its
  !> components (1 one, 2 ndim, 3 ndim^2), its type (1 real, 2 integer, 3 integer(8)), the
  !> predicate that allocates it (its name), whether a checkpoint needs it, its snapshot
  !> dataset ('' none) and its alias, unit exponents, scale-factor exponent a_exp + a_exp_gamma*gamma,
  !> description; and for this run whether the predicate holds (`needed`, the time bins'
  !> fields once a step has been taken) and whether this rank holds it (`allocated`).  Local.
  subroutine api_field_info(part, k, name, comps, kind, need, run_state, dataset, alias, dims, a_exp, &
                            a_exp_gamma, description, needed, is_allocated)
    use asph_session, only: sim
    use asph_state, only: run_field_needs
    use asph_particles, only: gas_fields, dm_fields, field_spec_t, need_names, gas_field_allocated, &
                              dm_field_allocated, N_NEEDS
    integer(c_int), intent(in) :: part, k
    character(len=20), intent(out) :: name, need, dataset, alias
    integer(c_int), intent(out) :: comps, kind, run_state, dims(5), needed, is_allocated
    real(c_double), intent(out) :: a_exp, a_exp_gamma
    character(len=240), intent(out) :: description
    type(field_spec_t) :: f
    logical :: on(N_NEEDS), exists
    on = run_field_needs(sim%cfg, sim%step > 0)
    if (part == 0) then
      f = gas_fields(k)
      exists = sim%cfg%phys%gas
      is_allocated = merge(1, 0, gas_field_allocated(sim%gas, int(k)))
    else
      f = dm_fields(k)
      exists = sim%cfg%phys%dark_matter
      is_allocated = merge(1, 0, dm_field_allocated(sim%dm, int(k)))
    end if
    name = f%name
    comps = f%comps
    kind = f%kind
    need = need_names(f%need)
    run_state = merge(1, 0, f%run_state)
    dataset = f%dataset
    alias = f%alias
    dims = f%dims
    a_exp = f%a_exp
    a_exp_gamma = f%a_exp_gamma
    description = f%description
    needed = merge(1, 0, exists .and. on(f%need))
  end subroutine api_field_info

  !> Fields ks(1:nf) of a table (part 0 gas, 1 dark matter) of every particle in the loaded
  !> order, one after another in the words of a particle (api_field_info's comps each): reals
  !> as they are, integers as reals, integer(8) bit for bit (read them back as int64); zeros
  !> for a field not allocated.  as_dataset = 1: the values its snapshot dataset stores (the
  !> ASPH metric M as the length tensor H = M^(-1/2), as asph_snapshot writes it).  One
  !> gather for all of them: collective once the run has started.
  subroutine api_get_fields(part, nf, ks, as_dataset, nwords, n, values)
    use asph_session, only: sim, session_gas, session_dm
    use asph_particles, only: gas_t, dm_t, field_view_t, gas_view, dm_view, gas_fields
    use asph_htensor, only: length_tensor
    integer(c_int), intent(in) :: part, nf, ks(nf), as_dataset, nwords, n
    real(c_double), intent(out) :: values(nwords, n)
    type(gas_t), target :: g
    type(dm_t), target :: d
    type(field_view_t) :: v
    integer :: f, i, w, nd, o, nw, words(3)
    values = 0.0_c_double
    if (n == 0) return
    if (part == 0) then
      call session_gas(g)
    else
      call session_dm(d)
    end if
    nd = sim%cfg%ndim
    words = [1, nd, nd*nd]              ! COMP_ONE, COMP_VEC, COMP_TEN
    o = 0
    do f = 1, nf
      nw = words(gas_or_dm_comps(ks(f)))
      if (part == 0) then
        v = gas_view(g, int(ks(f)))
      else
        v = dm_view(d, int(ks(f)))
      end if
      if (o + nw > nwords) return
      if (associated(v%r)) then
        values(o + 1:o + nw, :) = v%r(:, 1:n)
        if (part == 0 .and. as_dataset /= 0 .and. gas_fields(ks(f))%name == 'metric') then
          do i = 1, n
            values(o + 1:o + nw, i) = reshape(length_tensor(nd, reshape(v%r(:, i), [nd, nd])), [nw])
          end do
        end if
      else if (associated(v%i)) then
        values(o + 1:o + nw, :) = real(v%i(:, 1:n), c_double)
      else if (associated(v%l)) then
        do i = 1, n
          do w = 1, nw
            values(o + w, i) = transfer(v%l(w, i), 1.0_c_double)
          end do
        end do
      end if
      o = o + nw
    end do
  contains
    integer function gas_or_dm_comps(k)
      use asph_particles, only: dm_fields
      integer(c_int), intent(in) :: k
      if (part == 0) then
        gas_or_dm_comps = gas_fields(k)%comps
      else
        gas_or_dm_comps = dm_fields(k)%comps
      end if
    end function gas_or_dm_comps
  end subroutine api_get_fields

  !> This rank's share of the slab decomposition: its own gas, its halo copies, its own
  !> dark matter, its slab [slab_lo, slab_hi) along the slab axis (1-based axis), and how
  !> far its own particles lie outside that slab (0 when all are inside; through the
  !> periodic boundary if shorter).  Local.
  subroutine api_decomposition(ngas, nghost, ndm, axis, slab_lo, slab_hi, outside)
    use asph_session, only: sim
    use asph_domain, only: slab_distance
    integer(c_int), intent(out) :: ngas, nghost, ndm, axis
    real(c_double), intent(out) :: slab_lo, slab_hi, outside
    integer :: a, i
    ngas = sim%gas%n
    nghost = sim%gas%n_ghost
    ndm = sim%dm%n
    a = sim%dom%axis
    axis = a
    slab_lo = 0.0_c_double
    slab_hi = 0.0_c_double
    outside = 0.0_c_double
    if (.not. allocated(sim%dom%edges)) return
    slab_lo = sim%dom%edges(sim%dom%rank)
    slab_hi = sim%dom%edges(sim%dom%rank + 1)
    do i = 1, sim%gas%n
      outside = max(outside, slab_distance(sim%dom, sim%dom%rank, sim%gas%x(a, i)))
    end do
    do i = 1, sim%dm%n
      outside = max(outside, slab_distance(sim%dom, sim%dom%rank, sim%dm%x(a, i)))
    end do
  end subroutine api_decomposition

  subroutine api_clock(t, dt, step)
    use asph_session, only: sim
    real(c_double), intent(out) :: t, dt
    integer(8), intent(out) :: step
    t = sim%t
    dt = sim%dt
    step = sim%step
  end subroutine api_clock

  !> Seconds spent in each phase (names from api_phase_names).
  subroutine api_timers(nphase, seconds)
    use asph_session, only: sim
    use asph_timers, only: n_phases
    integer(c_int), intent(in) :: nphase
    real(c_double), intent(out) :: seconds(nphase)
    seconds = 0.0_c_double
    seconds(1:min(nphase, n_phases)) = sim%timers%seconds(1:min(nphase, n_phases))
  end subroutine api_timers

  !> The phase names, blank-separated, and how many there are.
  subroutine api_phase_names(nphase, names)
    use asph_timers, only: n_phases, phase_names
    integer(c_int), intent(out) :: nphase
    character(len=256), intent(out) :: names
    integer :: k
    nphase = n_phases
    names = ''
    do k = 1, n_phases
      names = trim(names)//' '//trim(phase_names(k))
    end do
  end subroutine api_phase_names

  subroutine api_error_message(message)
    use asph_errors, only: last_error_message
    character(len=512), intent(out) :: message
    message = last_error_message()
  end subroutine api_error_message

  !> The facts of the last state error: step, particle id (-1: none), the step dt, the
  !> criterion that limited it and the failing quantity (asph_errors' error_facts_t).
  subroutine api_error_facts(step, particle, dt, criterion, quantity)
    use asph_errors, only: last_error_facts, error_facts_t
    integer(8), intent(out) :: step, particle
    real(c_double), intent(out) :: dt
    character(len=32), intent(out) :: criterion, quantity
    type(error_facts_t) :: f
    f = last_error_facts()
    step = f%step
    particle = f%particle
    dt = f%dt
    criterion = f%criterion
    quantity = f%quantity
  end subroutine api_error_facts

  !> Write the configuration the engine uses, every value resolved (tests compare it
  !> with the Python driver's defaults).
  subroutine api_write_resolved(path, ierr)
    use asph_session, only: sim
    use asph_scene, only: write_resolved_scene
    character(len=*), intent(in) :: path
    integer(c_int), intent(out) :: ierr
    integer :: e
    call write_resolved_scene(path, sim%cfg, e)
    ierr = e
  end subroutine api_write_resolved

  !> Pairs in this rank's list, list builds and reuses so far, distance tests of the
  !> Time bins (timestep = 'bins'): the run's counters (steps of the smallest active bin,
  !> gas and dark-matter particle updates, limiter wake-ups) and the occupation of bins
  !> 0..50 by the gas and the dark matter on all ranks (collective = 1: every rank must
  !> call it), or on this rank only (collective = 0: the progress line of rank 0).
  subroutine api_bins(collective, counters, gas_hist, dm_hist)
    use asph_session, only: sim
    use asph_timebins, only: bin_histogram
    use asph_domain, only: sum_ints_across
    integer(c_int), intent(in) :: collective
    integer(8), intent(out) :: counters(4)
    integer(c_int), intent(out) :: gas_hist(0:50), dm_hist(0:50)
    integer :: mine(0:50, 2)
    counters = [sim%tl%syncs, sim%tl%gas_updates, sim%tl%dm_updates, sim%tl%wakes]
    mine = 0
    if (allocated(sim%gas%tbin)) mine(:, 1) = bin_histogram(50, sim%gas%tbin(1:sim%gas%n))
    if (allocated(sim%dm%tbin)) mine(:, 2) = bin_histogram(50, sim%dm%tbin(1:sim%dm%n))
    if (sim%shared_out .and. collective /= 0) then
      call sum_ints_across(sim%dom, mine(:, 1))
      call sum_ints_across(sim%dom, mine(:, 2))
    end if
    gas_hist = mine(:, 1)
    dm_hist = mine(:, 2)
  end subroutine api_bins

  !> Each particle's time bin in the loaded order (-1: no bins, timestep = 'global' or not
  !> started).  Collective once the run has started.
  subroutine api_get_bins(ngas, ndm, gas_bins, dm_bins)
    use asph_session, only: session_gas, session_dm
    use asph_particles, only: gas_t, dm_t
    integer(c_int), intent(in) :: ngas, ndm
    integer(c_int), intent(out) :: gas_bins(ngas), dm_bins(ndm)
    type(gas_t) :: g
    type(dm_t) :: d
    gas_bins = -1
    dm_bins = -1
    if (ngas > 0) then
      call session_gas(g)
      if (allocated(g%tbin)) gas_bins = g%tbin(1:ngas)
    end if
    if (ndm > 0) then
      call session_dm(d)
      if (allocated(d%tbin)) dm_bins = d%tbin(1:ndm)
    end if
  end subroutine api_get_bins

  !> last build.
  subroutine api_pairs(npairs, builds, reuses, candidates, partial)
    use asph_session, only: sim
    integer(8), intent(out) :: npairs, builds, reuses, candidates, partial
    npairs = sim%pairs%n
    builds = sim%pairs%builds
    reuses = sim%pairs%total_reuses
    candidates = sim%pairs%candidates
    partial = sim%pairs%partial
  end subroutine api_pairs

  !> This rank's pair list as particle ids (npairs from api_pairs), for tests of its
  !> completeness against brute force.
  subroutine api_pair_list(npairs, id_i, id_j)
    use asph_session, only: sim
    integer(8), intent(in) :: npairs
    integer(8), intent(out) :: id_i(npairs), id_j(npairs)
    integer :: k
    do k = 1, int(min(npairs, int(sim%pairs%n, 8)))
      id_i(k) = sim%gas%id(sim%pairs%i(k))
      id_j(k) = sim%gas%id(sim%pairs%j(k))
    end do
  end subroutine api_pair_list

  !> Time bins, for tests of the pair list: this rank's own gas particles (ids) and whether
  !> each was active at the last tick (its step ended there: it began a new step at it, or
  !> the tick ended the block).  All .false. without bins.
  subroutine api_last_active(n, ids, active)
    use asph_session, only: sim
    integer(8), intent(in) :: n
    integer(8), intent(out) :: ids(n)
    integer(c_int), intent(out) :: active(n)
    integer :: i
    ids = -1
    active = 0
    do i = 1, int(min(n, int(sim%gas%n, 8)))
      ids(i) = sim%gas%id(i)
      if (.not. allocated(sim%gas%ti_end)) cycle
      if (sim%gas%ti_beg(i) == sim%tl%ti .or. sim%gas%ti_end(i) == sim%tl%ti) active(i) = 1
    end do
  end subroutine api_last_active

  !> The active operators, as the run log and snapshots name them.
  subroutine api_physics(text)
    use asph_session, only: sim
    use asph_physics, only: describe_physics
    character(len=200), intent(out) :: text
    text = describe_physics(sim%cfg%phys)
  end subroutine api_physics

  !> Free every array of the session.
  subroutine api_release()
    use asph_session, only: sim
    use asph_state, only: state_t
    use asph_gravity, only: gravity_release
    use asph_warnings, only: reset_warnings
    use asph_checks, only: reset_pace
    type(state_t) :: fresh
    call gravity_release(sim%grav)     ! FFTW plans and buffers first; then every array
    sim = fresh
    call reset_warnings()              ! a new run's warnings and pace record
    call reset_pace()
  end subroutine api_release

  !> The oldest warning line waiting to be printed (got = 0: none; asph_warnings).
  subroutine api_next_warning(text, got)
    use asph_warnings, only: next_warning_line
    character(len=512), intent(out) :: text
    integer(c_int), intent(out) :: got
    logical :: have
    call next_warning_line(text, have)
    got = merge(1, 0, have)
  end subroutine api_next_warning

  !> Warnings raised so far (every occurrence) and the kinds among them.
  subroutine api_warning_counts(total, nkinds)
    use asph_warnings, only: warning_total, warning_kinds
    integer(8), intent(out) :: total
    integer(c_int), intent(out) :: nkinds
    total = warning_total()
    nkinds = warning_kinds()
  end subroutine api_warning_counts

  !> Kind k's summary line: 'kind: N times (steps a-b); first: <message>'.
  subroutine api_warning_summary(k, text)
    use asph_warnings, only: warning_summary
    integer(c_int), intent(in) :: k
    character(len=512), intent(out) :: text
    text = warning_summary(int(k))
  end subroutine api_warning_summary
  !> The engine's kernel W(r, h) and gradient factor g (grad W = g x) at r^2 = r2(k),
  !> for tests against independent quadrature.
  subroutine api_kernel(ndim, n, r2, h, w, g)
    use asph_kernel, only: kernel_norm, kernel_w, kernel_w_grad_factor
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: r2(n), h
    real(c_double), intent(out) :: w(n), g(n)
    real(c_double) :: norm_h, inv_h2
    norm_h = kernel_norm(int(ndim))/h**ndim
    inv_h2 = 1.0_c_double/h**2
    w = kernel_w(r2, norm_h, inv_h2)
    g = kernel_w_grad_factor(w, inv_h2)
  end subroutine api_kernel

  !> The engine's pair search on its own (one rank's full range), for tests against
  !> brute force: returns the first npairs of pi, pj (1-based) and the total found.
  subroutine api_find_pairs(ndim, n, x, radius, box_size, periodic, maxpairs, pi, pj, npairs, ierr)
    use asph_box, only: box_t
    use asph_neighbours, only: pairs_t, build_pairs
    integer(c_int), intent(in) :: ndim, n, periodic, maxpairs
    real(c_double), intent(in) :: x(ndim, n), radius(n), box_size(ndim)
    integer(c_int), intent(out) :: pi(maxpairs), pj(maxpairs), npairs, ierr
    type(box_t) :: box
    type(pairs_t) :: pairs
    integer :: e, k
    box%ndim = ndim
    box%size(1:ndim) = box_size
    box%periodic = periodic /= 0
    call build_pairs(box, x, radius, 1, int(n), pairs, e)
    ierr = e
    npairs = pairs%n
    pi = 0
    pj = 0
    do k = 1, min(pairs%n, int(maxpairs))
      pi(k) = pairs%i(k)
      pj(k) = pairs%j(k)
    end do
  end subroutine api_find_pairs

  !> The same with ASPH metrics: a pair is listed when x^T M_i x or x^T M_j x is below
  !> eta_cut^2 (build_pairs' ellipsoids); `radius` (eta_cut times each longest axis) only
  !> sizes the cells.
  subroutine api_find_pairs_aniso(ndim, n, x, metric, radius, eta_cut, box_size, periodic, maxpairs, pi, pj, &
                                  npairs, ierr)
    use asph_box, only: box_t
    use asph_neighbours, only: pairs_t, build_pairs
    integer(c_int), intent(in) :: ndim, n, periodic, maxpairs
    real(c_double), intent(in) :: x(ndim, n), metric(ndim, ndim, n), radius(n), eta_cut, box_size(ndim)
    integer(c_int), intent(out) :: pi(maxpairs), pj(maxpairs), npairs, ierr
    type(box_t) :: box
    type(pairs_t) :: pairs
    integer :: e, k
    box%ndim = ndim
    box%size(1:ndim) = box_size
    box%periodic = periodic /= 0
    call build_pairs(box, x, radius, 1, int(n), pairs, e, metric, eta_cut)
    ierr = e
    npairs = pairs%n
    pi = 0
    pj = 0
    do k = 1, min(pairs%n, int(maxpairs))
      pi(k) = pairs%i(k)
      pj(k) = pairs%j(k)
    end do
  end subroutine api_find_pairs_aniso
  !> ASPH: set the particles' smoothing tensors from length tensors H (eigenvalues = the
  !> principal smoothing lengths); call after api_load_gas, before the first evolve.
  subroutine api_load_tensors(ndim, n, h, ierr)
    use asph_session, only: sim
    use asph_particles, only: allocate_gas_fields, N_NEEDS, NEED_ASPH
    use asph_matrix, only: sym_eigen, sym_function
    use asph_errors, only: raise_error, ERR_INPUT
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: h(ndim, ndim, n)
    integer(c_int), intent(out) :: ierr
    real(c_double) :: lam(ndim), vec(ndim, ndim)
    integer :: i, e
    logical :: tensors(N_NEEDS)
    ierr = 0
    if (n /= sim%gas%n .or. ndim /= sim%cfg%ndim .or. .not. sim%cfg%phys%anisotropic) then
      call raise_error(ERR_INPUT, 'smoothing tensors need hydro = ''asph'' and one tensor per gas particle', e)
      ierr = e
      return
    end if
    tensors = .false.
    tensors(NEED_ASPH) = .true.             ! the ASPH fields only; the rest come at the start
    call allocate_gas_fields(sim%gas, int(ndim), tensors)
    do i = 1, n
      call sym_eigen(int(ndim), 0.5_c_double*(h(:, :, i) + transpose(h(:, :, i))), lam, vec)
      if (.not. (minval(lam) > 0.0_c_double)) then
        call raise_error(ERR_INPUT, 'initial conditions: a smoothing tensor is not positive definite', e)
        ierr = e
        return
      end if
      sim%gas%metric(:, :, i) = sym_function(int(ndim), vec, 1.0_c_double/lam**2)
    end do
    sim%forces_ready = .false.
  end subroutine api_load_tensors

  !> ASPH and the switch: length tensors H, velocity gradients and switch states (zeros
  !> where the physics does not have them).
  subroutine api_get_tensors(ndim, n, h, sigma, visc_on, h_lo, h_hi)
    use asph_session, only: session_gas
    use asph_particles, only: gas_t
    use asph_htensor, only: length_tensor
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(out) :: h(ndim, ndim, n), sigma(ndim, ndim, n), visc_on(n), h_lo(n), h_hi(n)
    type(gas_t) :: g
    integer :: i
    call session_gas(g)          ! collective once the run has started
    h = 0.0_c_double
    sigma = 0.0_c_double
    h_lo = g%h(1:n)
    h_hi = g%h(1:n)
    visc_on = 0.0_c_double
    if (allocated(g%visc_on)) visc_on = g%visc_on(1:n)
    if (allocated(g%metric)) then
      do i = 1, n
        h(:, :, i) = length_tensor(int(ndim), g%metric(:, :, i))
      end do
      h_lo = g%h_lo(1:n)
      h_hi = g%h_hi(1:n)
    end if
    if (allocated(g%sigma)) sigma = g%sigma(:, :, 1:n)
  end subroutine api_get_tensors

  !> The ASPH pair kernel W_ij = (W_i + W_j)/2, W_k(x) = C_D sqrt(det M_k) exp(-x^T M_k x), and
  !> its gradient grad_i W_ij at n separations x = x_i - x_j, for metrics M_i = mi, M_j = mj
  !> (mi = mj: one particle's kernel), evaluated as the force loop does (the gradient is
  !> asph_hydro's aniso_pair_gradient, asph_flavour_pairs.inc); tests against quadrature and finite differences.
  subroutine api_kernel_aniso(ndim, n, x, mi, mj, w, grad)
    use asph_kinds, only: max_dim
    use asph_kernel, only: kernel_norm, kernel_w
    use asph_matrix, only: determinant, sym_quadratic
    use asph_hydro, only: aniso_pair_gradient
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), mi(ndim, ndim), mj(ndim, ndim)
    real(c_double), intent(out) :: w(n), grad(ndim, n)
    integer :: k
    real(c_double) :: norm_i, norm_j, wi, wj, dx(max_dim), gw(max_dim)
    norm_i = kernel_norm(int(ndim))*sqrt(determinant(int(ndim), mi))
    norm_j = kernel_norm(int(ndim))*sqrt(determinant(int(ndim), mj))
    dx = 0.0_c_double
    do k = 1, n
      dx(1:ndim) = x(:, k)
      wi = kernel_w(sym_quadratic(int(ndim), mi, dx), norm_i, 1.0_c_double)
      wj = kernel_w(sym_quadratic(int(ndim), mj, dx), norm_j, 1.0_c_double)
      w(k) = 0.5_c_double*(wi + wj)
      call aniso_pair_gradient(int(ndim), mi, mj, wi, wj, dx, gw)
      grad(:, k) = gw(1:ndim)
    end do
  end subroutine api_kernel_aniso

  !> One metric update M <- E^T M E, E = expm(-dt sigma) (tests against the exact
  !> deformation of an ellipsoid).
  subroutine api_evolve_metric(ndim, dt, sigma, m, m_new)
    use asph_htensor, only: evolve_metric
    integer(c_int), intent(in) :: ndim
    real(c_double), intent(in) :: dt, sigma(ndim, ndim), m(ndim, ndim)
    real(c_double), intent(out) :: m_new(ndim, ndim)
    m_new = m
    call evolve_metric(int(ndim), dt, sigma, m_new)
  end subroutine api_evolve_metric

  !> Shock tracking's test: does det(I + t sigma) vanish for some t in (0, horizon]?
  subroutine api_inverts_within(ndim, sigma, horizon, fires)
    use asph_viscosity, only: inverts_within
    integer(c_int), intent(in) :: ndim
    real(c_double), intent(in) :: sigma(ndim, ndim), horizon
    integer(c_int), intent(out) :: fires
    fires = merge(1, 0, inverts_within(int(ndim), sigma, horizon))
  end subroutine api_inverts_within
end module asph_api
