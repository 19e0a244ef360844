!> f2py-facing entry points of the PM Poisson solver (tests and benchmarks; the integrator
!> calls asph_pm directly).  Plain c_double/c_int arrays, an `ierr` on every call that can
!> fail (message: pm_api_error_message).  One solver per process, held in asph_pm_session.
!> Every call except pm_api_timers/pm_api_layout/pm_api_error_message is collective.
module asph_pm_api
  use, intrinsic :: iso_c_binding, only: c_double, c_int
  implicit none
  private
  public :: pm_api_create, pm_api_destroy, pm_api_accelerations, pm_api_accelerations_potential, &
            pm_api_density_mesh, pm_api_potential_mesh, pm_api_timers, pm_api_timers_reset, &
            pm_api_phase_names, pm_api_layout, pm_api_error_message, pm_api_time_transforms, &
            pm_api_accelerations_into

contains

  !> Create the solver on a communicator (mpi4py's comm.py2f()): ndim = 1, 2 or 3, n_mesh
  !> points per dimension, cubic box of side box_size, finite-difference gradient of
  !> gradient_order = 4 (default) or 2 points; influence = 0 (default: the discrete -1/K^2)
  !> or 1 (the optimal influence function with a reference cloud of reference_sigma cells,
  !> default 0.5; an experiment, see docs/pm-gravity.md); assignment = 0 (default: CIC) or
  !> 1 (TSC).
  subroutine pm_api_create(fcomm, ndim, n_mesh, box_size, gradient_order, ierr, influence, reference_sigma, &
                           assignment)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_create
    use asph_domain, only: domain_t, domain_init
    use asph_errors, only: clear_error
    use asph_kinds, only: dp
    integer(c_int), intent(in) :: fcomm, ndim, n_mesh
    real(c_double), intent(in) :: box_size
    !f2py integer(c_int) optional, intent(in) :: gradient_order = 4
    integer(c_int), intent(in) :: gradient_order
    integer(c_int), intent(out) :: ierr
    !f2py integer(c_int) optional, intent(in) :: influence = 0
    integer(c_int), intent(in) :: influence
    !f2py real(c_double) optional, intent(in) :: reference_sigma = 0.5
    real(c_double), intent(in) :: reference_sigma
    !f2py integer(c_int) optional, intent(in) :: assignment = 0
    integer(c_int), intent(in) :: assignment
    character(len=8) :: kind_g, kind_a
    type(domain_t) :: dom
    integer :: e
    call clear_error()
    call domain_init(dom, int(fcomm), e)
    kind_g = 'discrete'
    if (influence == 1) kind_g = 'optimal'
    kind_a = 'cic'
    if (assignment == 1) kind_a = 'tsc'
    if (assignment /= 0 .and. assignment /= 1) kind_a = '?'
    if (e == 0) call pm_create(pm_session, int(ndim), int(n_mesh), real(box_size, dp), dom, e, &
                               int(gradient_order), trim(kind_g), real(reference_sigma, dp), trim(kind_a))
    ierr = e
  end subroutine pm_api_create

  subroutine pm_api_destroy()
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_destroy
    call pm_destroy(pm_session)
  end subroutine pm_api_destroy

  !> acc(ndim, n) = g~ = -grad Phi~ at this rank's particles x(ndim, n), masses m(n).
  subroutine pm_api_accelerations(ndim, n, x, m, acc, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_accelerations
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), m(n)
    real(c_double), intent(out) :: acc(ndim, n)
    integer(c_int), intent(out) :: ierr
    integer :: e
    call pm_accelerations(pm_session, x, m, acc, e)
    ierr = e
  end subroutine pm_api_accelerations

  !> As pm_api_accelerations, into the caller's array acc(ndim, n) (Fortran order, float64):
  !> no new output array per call (the benchmark's and a time loop's way).
  subroutine pm_api_accelerations_into(ndim, n, x, m, acc, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_accelerations
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), m(n)
    real(c_double), intent(inout) :: acc(ndim, n)
    integer(c_int), intent(out) :: ierr
    integer :: e
    call pm_accelerations(pm_session, x, m, acc, e)
    ierr = e
  end subroutine pm_api_accelerations_into

  !> As pm_api_accelerations, and pot(n) = Phi~ interpolated at the particles (CIC or TSC).
  subroutine pm_api_accelerations_potential(ndim, n, x, m, acc, pot, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_accelerations
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), m(n)
    real(c_double), intent(out) :: acc(ndim, n), pot(n)
    integer(c_int), intent(out) :: ierr
    integer :: e
    call pm_accelerations(pm_session, x, m, acc, e, pot)
    ierr = e
  end subroutine pm_api_accelerations_potential

  !> The CIC (or TSC) density rho~ of the particles (each rank passes its own) on the full mesh,
  !> rho(i+1, j+1, k+1) at (i, j, k) Delta; shape (N, 1, 1), (N, N, 1) or (N, N, N).
  subroutine pm_api_density_mesh(ndim, n, x, m, nx, ny, nz, rho, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_density, pm_gather_mesh, PM_MESH_DENSITY
    use asph_kinds, only: dp
    integer(c_int), intent(in) :: ndim, n, nx, ny, nz
    real(c_double), intent(in) :: x(ndim, n), m(n)
    real(c_double), intent(out) :: rho(nx, ny, nz)
    integer(c_int), intent(out) :: ierr
    real(dp), allocatable :: full(:)
    integer :: e
    rho = 0.0_c_double
    call pm_density(pm_session, x, m, e)
    if (e == 0) then
      allocate(full(size(rho)))
      call pm_gather_mesh(pm_session, PM_MESH_DENSITY, full, e)
      if (e == 0) rho = reshape(full, [nx, ny, nz])
    end if
    ierr = e
  end subroutine pm_api_density_mesh

  !> The mesh potential Phi~ of the last pm_api_accelerations* call, full mesh as above.
  subroutine pm_api_potential_mesh(nx, ny, nz, phi, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_gather_mesh, PM_MESH_POTENTIAL
    use asph_kinds, only: dp
    integer(c_int), intent(in) :: nx, ny, nz
    real(c_double), intent(out) :: phi(nx, ny, nz)
    integer(c_int), intent(out) :: ierr
    real(dp), allocatable :: full(:)
    integer :: e
    phi = 0.0_c_double
    allocate(full(size(phi)))
    call pm_gather_mesh(pm_session, PM_MESH_POTENTIAL, full, e)
    if (e == 0) phi = reshape(full, [nx, ny, nz])
    ierr = e
  end subroutine pm_api_potential_mesh

  !> This rank's seconds per phase (names: pm_api_phase_names) and pm_api_accelerations*
  !> calls since creation or pm_api_timers_reset.
  subroutine pm_api_timers(seconds, ncalls)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_n_phases
    real(c_double), intent(out) :: seconds(5)
    integer(c_int), intent(out) :: ncalls
    seconds = 0.0_c_double
    seconds(1:min(5, pm_n_phases)) = pm_session%seconds(1:min(5, pm_n_phases))
    ncalls = int(pm_session%calls, c_int)
  end subroutine pm_api_timers

  subroutine pm_api_timers_reset()
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_timers_reset
    call pm_timers_reset(pm_session)
  end subroutine pm_api_timers_reset

  !> The phase names, blank-separated.
  subroutine pm_api_phase_names(names)
    use asph_pm, only: pm_n_phases, pm_phase_names
    character(len=80), intent(out) :: names
    integer :: k
    names = ''
    do k = 1, pm_n_phases
      names = trim(names)//' '//trim(pm_phase_names(k))
    end do
    names = adjustl(names)
  end subroutine pm_api_phase_names

  !> This rank's slab: planes [start, start + nloc) of the last coordinate (2D/3D; in 1D
  !> nloc = 1, start = 0: the mesh is replicated).  ready = 1 once created.
  subroutine pm_api_layout(ready, nloc, start, nranks)
    use asph_pm_session, only: pm_session
    integer(c_int), intent(out) :: ready, nloc, start, nranks
    ready = merge(1, 0, pm_session%ready)
    nloc = pm_session%nloc
    start = pm_session%start
    nranks = pm_session%nranks
  end subroutine pm_api_layout

  !> Seconds of one bare forward + backward FFTW transform pair of the solver's mesh (the
  !> best of nrep, maximum over ranks; the mesh contents are destroyed).  Collective.
  subroutine pm_api_time_transforms(nrep, seconds, ierr)
    use asph_pm_session, only: pm_session
    use asph_pm, only: pm_time_transforms
    integer(c_int), intent(in) :: nrep
    real(c_double), intent(out) :: seconds
    integer(c_int), intent(out) :: ierr
    integer :: e
    call pm_time_transforms(pm_session, int(nrep), seconds, e)
    ierr = e
  end subroutine pm_api_time_transforms

  subroutine pm_api_error_message(message)
    use asph_errors, only: last_error_message
    character(len=512), intent(out) :: message
    message = last_error_message()
  end subroutine pm_api_error_message
end module asph_pm_api
