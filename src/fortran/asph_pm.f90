!> Particle-mesh Poisson solver for the comoving, mean-subtracted potential (PHYSICS.md §9).
!>
!>   lap Phi~ = 4 pi G (rho~ - rho~bar),  4 pi G = 3/2 (code units, PHYSICS.md §1.6),
!>   g~ = -grad Phi~  at the particles.
!>
!> Choices (docs/pm-gravity.md):
!> * CIC assignment and CIC interpolation with the same weights (§9.1); mesh point i at i*Delta.
!>   Option (pm_create assignment = 'tsc', scene &pm assignment): TSC both ways, the cloud on
!>   the three points i0-1..i0+1 (i0 the nearest) per dimension; routed to the owners of its
!>   three slab planes; ghost planes unchanged (each plane's owner interpolates it).
!> * Discrete Green's function -1/K^2, K^2 = (4/Delta^2) sum_d sin^2(pi n_d/N); k = 0 set to 0.
!> * Finite-difference gradient on the mesh potential, 4-point (default) or 2-point.
!> * 2D and 3D: FFTW-MPI slabs.  Fortran mesh rho(x, [y,] z) is declared to FFTW in reversed
!>   order, so the distributed dimension is the LAST coordinate (y in 2D, z in 3D).  Internally
!>   every mesh is a rank-3 array (axis1, axis2, axis3): 1D (N,1,1), 2D (N,1,N), 3D (N,N,N);
!>   axis 3 is the slab axis.
!> * 1D: a serial FFTW plan on every rank; each rank deposits its particles into the full
!>   mesh, an MPI_Allreduce sums the density, every rank solves the (tiny) problem redundantly.
!> * Particle routing (2D/3D): a rank may hold any particles (the engine hands each rank the
!>   particles of its own slab, asph_domain, so little travels).  Each
!>   particle's position and mass go (MPI_Alltoallv) to the owner(s) of the two slab planes its
!>   CIC cloud touches (one owner, or two at a slab edge) other than the holder itself (its own
!>   planes are deposited and interpolated in place, no copy); each rank deposits only into
!>   its own planes, so no ghost planes are needed for the density.  The owners interpolate
!>   the acceleration (and potential) from their own planes and send the partial sums back
!>   along the reverse Alltoallv; the holder adds them.  The gradient along the slab axis needs
!>   ghost planes of the potential (2 on each side), exchanged with a precomputed Alltoallv that
!>   also works when a slab is thinner than the stencil or empty (N not divisible by ranks).
!> * Acceleration mesh (1D, 3D) interpolated by CIC; 2D interpolates the finite differences of
!>   the potential at the particles directly (docs/pm-gravity.md, "Benchmark").
!>
!> Every entry point is collective over the communicator given to pm_create.
module asph_pm
  use, intrinsic :: iso_c_binding
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use mpi_f08
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INPUT, ERR_STATE, ERR_INTERNAL, raise_error
  use asph_domain, only: domain_t
  implicit none
  private
  include 'fftw3-mpi.f03'

  public :: pm_t, pm_create, pm_destroy, pm_accelerations, pm_density, pm_gather_mesh, &
            pm_timers_reset, pm_mesh_size, pm_time_transforms
  public :: pm_params_t, read_pm_nml, write_pm_nml

  !> The scene's namelist group `&pm` (read only when gravity = 'pm').
  type :: pm_params_t
    integer :: n_mesh = 64          !< mesh points per dimension
    integer :: gradient_order = 4   !< finite-difference gradient: 4 or 2 points
    character(len=8) :: assignment = 'cic'   !< mass assignment and interpolation: 'cic' or 'tsc'
  end type pm_params_t

  !> Timed phases (seconds per rank, accumulated until pm_timers_reset).
  integer, parameter, public :: pm_n_phases = 5
  integer, parameter, public :: PM_PH_ASSIGN = 1, PM_PH_FFT = 2, PM_PH_GREEN = 3, &
                                PM_PH_INTERP = 4, PM_PH_COMM = 5
  character(len=10), parameter, public :: pm_phase_names(pm_n_phases) = [character(len=10) :: &
    'assign', 'fft', 'green_grad', 'interp', 'comm']
  !> Which mesh pm_gather_mesh returns.
  integer, parameter, public :: PM_MESH_DENSITY = 1, PM_MESH_POTENTIAL = 2

  real(dp), parameter :: four_pi_g = 1.5_dp   !< code units, PHYSICS.md §1.6
  integer, parameter :: blk = 256              !< particles per block of the CIC loops

  logical, save :: fftw_mpi_ready = .false.

  type :: pm_t
    logical :: ready = .false.
    integer :: ndim = 0
    integer :: n = 0                      !< mesh points per dimension
    real(dp) :: box = 1.0_dp              !< side of the cubic/square box
    real(dp) :: delta = 1.0_dp            !< mesh spacing box/n
    real(dp) :: inv_delta = 1.0_dp        !< n/box
    real(dp) :: rn = 0.0_dp               !< real(n)
    integer :: order = 4                  !< finite-difference gradient: 2 or 4 points
    logical :: tsc = .false.              !< TSC assignment/interpolation (else CIC)
    integer :: ng = 0                     !< ghost planes of the potential each side (slab axis)
    logical :: distributed = .false.      !< .true. in 2D and 3D (FFTW-MPI slabs)
    type(MPI_Comm) :: comm                !< a duplicate of the caller's communicator
    integer :: rank = 0, nranks = 1
    integer :: nax(3) = 1                 !< extents of the three internal axes
    integer :: axis_of_dim(3) = 0         !< internal axis of coordinate d
    integer :: n1pad = 0                  !< 2*(n/2+1): padded first axis of the in-place r2c
    integer :: nloc = 0, start = 0        !< this rank's planes of axis 3: [start, start+nloc)
    integer, allocatable :: nloc_all(:), start_all(:)   !< (0:nranks-1)
    integer, allocatable :: owner(:)                    !< (0:nax(3)-1) rank owning each plane
    type(c_ptr) :: buf = c_null_ptr, plan_fwd = c_null_ptr, plan_bwd = c_null_ptr
    real(c_double), pointer, contiguous :: r(:, :, :) => null()              !< (n1pad, nax2, nloc)
    complex(c_double_complex), pointer, contiguous :: c(:, :, :) => null()   !< (n/2+1, nax2, nloc)
    real(dp), allocatable :: phi(:, :, :)      !< potential (n, nax2, 1-ng:nloc+ng)
    real(dp), allocatable :: accm(:, :, :, :)  !< (ndim, n, nax2, nloc): -grad phi on the mesh
    real(dp), allocatable :: s2(:)             !< sin^2(pi j/n), j = 0..n-1
    real(dp), allocatable :: green(:, :, :)    !< influence = 'optimal': G_k (incl. 1/N^ndim), (n/2+1, nax2, nloc)
    integer, allocatable :: ip1(:), im1(:), ip2(:), im2(:)   !< periodic neighbours, 1-based
    ! ghost-plane exchange of the potential along axis 3 (precomputed in pm_create)
    integer, allocatable :: gs_cnt(:), gs_dsp(:), gr_cnt(:), gr_dsp(:)  !< in doubles, (0:nranks-1)
    integer, allocatable :: gs_plane(:)   !< local planes (1..nloc) to send, in buffer order
    integer, allocatable :: gr_slot(:)    !< ghost slots to fill from the receive buffer
    integer, allocatable :: gc_src(:), gc_dst(:)   !< ghost slots filled from this rank's planes
    ! particle routing (2D/3D on several ranks): buffers kept between calls (no page faults)
    integer :: rt_nsend = 0, rt_nrecv = 0
    integer, allocatable :: rt_dest(:, :), rt_sidx(:)            !< owners of each particle (3, n); send slots
    integer, allocatable :: rt_scnt(:), rt_rcnt(:), rt_sdsp(:), rt_rdsp(:)   !< in particles, (0:nranks-1)
    real(dp), allocatable :: rt_sbuf(:, :), rt_rbuf(:, :), rt_vbuf(:, :)    !< (ndim+1, slots)
    logical :: density_valid = .false.    !< r holds the density (after pm_density)
    logical :: potential_valid = .false.  !< phi holds the potential of the last solve
    real(dp) :: seconds(pm_n_phases) = 0.0_dp
    integer(i8) :: calls = 0              !< pm_accelerations calls since pm_timers_reset
  end type pm_t

contains

  subroutine read_pm_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(pm_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    integer :: n_mesh, gradient_order, ios
    character(len=8) :: assignment
    character(len=msg_len) :: iom
    namelist /pm/ n_mesh, gradient_order, assignment
    n_mesh = p%n_mesh
    gradient_order = p%gradient_order
    assignment = p%assignment
    ierr = 0
    rewind(unit)
    read(unit, nml=pm, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &pm: '//trim(iom), ierr)
      return
    end if
    if (n_mesh < 4 .or. n_mesh > 32768) then
      call raise_error(ERR_INPUT, 'scene group &pm: n_mesh must lie in [4, 32768]', ierr)
      return
    end if
    if (gradient_order /= 2 .and. gradient_order /= 4) then
      call raise_error(ERR_INPUT, 'scene group &pm: gradient_order must be 2 or 4', ierr)
      return
    end if
    if (assignment /= 'cic' .and. assignment /= 'tsc') then
      call raise_error(ERR_INPUT, "scene group &pm: assignment must be 'cic' or 'tsc'", ierr)
      return
    end if
    p = pm_params_t(n_mesh, gradient_order, assignment)
  end subroutine read_pm_nml

  subroutine write_pm_nml(unit, p)
    integer, intent(in) :: unit
    type(pm_params_t), intent(in) :: p
    integer :: n_mesh, gradient_order
    character(len=8) :: assignment
    namelist /pm/ n_mesh, gradient_order, assignment
    n_mesh = p%n_mesh
    gradient_order = p%gradient_order
    assignment = p%assignment
    write(unit, nml=pm)
  end subroutine write_pm_nml

  !> Seconds per forward + backward transform pair of this solver's plans (the bare
  !> FFTW cost the benchmark compares the whole force with), the minimum over nrep
  !> repetitions, maximum over ranks.  Transforms the mesh buffer's current content (after
  !> a force computation: the potential), rescaled between repetitions.  Collective.
  subroutine pm_time_transforms(pm, nrep, seconds, ierr)
    type(pm_t), intent(inout) :: pm
    integer, intent(in) :: nrep
    real(dp), intent(out) :: seconds
    integer, intent(out) :: ierr
    real(dp) :: t0, best
    integer :: k, e
    ierr = 0
    seconds = 0.0_dp
    if (.not. pm%ready) then
      call raise_error(ERR_STATE, 'pm_time_transforms: the PM solver has not been created', ierr)
      return
    end if
    best = huge(1.0_dp)
    do k = 1, max(1, nrep)
      pm%r = pm%r*(1.0_dp/real(pm%n, dp)**pm%ndim)   ! the mesh's own data, kept finite
      call MPI_Barrier(pm%comm, e)
      t0 = MPI_Wtime()
      if (pm%distributed) then
        call fftw_mpi_execute_dft_r2c(pm%plan_fwd, pm%r, pm%c)
        call fftw_mpi_execute_dft_c2r(pm%plan_bwd, pm%c, pm%r)
      else
        call fftw_execute_dft_r2c(pm%plan_fwd, pm%r, pm%c)
        call fftw_execute_dft_c2r(pm%plan_bwd, pm%c, pm%r)
      end if
      best = min(best, MPI_Wtime() - t0)
    end do
    call MPI_Allreduce(best, seconds, 1, MPI_DOUBLE_PRECISION, MPI_MAX, pm%comm, e)
    pm%density_valid = .false.
    pm%potential_valid = .false.
  end subroutine pm_time_transforms

  !> Set up the mesh, the FFTW plans and the slab layout.  Collective over dom%comm.
  !> gradient_order: 4 (default) or 2.  influence: 'discrete' (default, -1/K^2) or
  !> 'optimal' (Hockney & Eastwood's optimal influence function for CIC and this gradient,
  !> reference force of Gaussian clouds of width reference_sigma cells, default 0.5; an
  !> experiment, not a scene key: see docs/pm-gravity.md for why it is not the default).
  !> assignment: 'cic' (default) or 'tsc' (triangular-shaped cloud, the same kernel for the
  !> assignment and the interpolation).
  subroutine pm_create(pm, ndim, n_mesh, box_size, dom, ierr, gradient_order, influence, reference_sigma, &
                       assignment)
    type(pm_t), intent(inout) :: pm
    integer, intent(in) :: ndim, n_mesh
    real(dp), intent(in) :: box_size
    type(domain_t), intent(in) :: dom
    integer, intent(out) :: ierr
    integer, intent(in), optional :: gradient_order
    character(len=*), intent(in), optional :: influence
    real(dp), intent(in), optional :: reference_sigma   !< 'optimal': reference cloud width, cells (0.5)
    character(len=*), intent(in), optional :: assignment
    integer(c_intptr_t) :: alloc_local, ln0, l0s, nn, nh
    integer :: order, e, k, j, mine(5), lo(5), hi(5), kind_g, kind_a

    ierr = 0
    call pm_destroy(pm)
    order = 4
    if (present(gradient_order)) order = gradient_order
    if (ndim < 1 .or. ndim > 3) then
      call raise_error(ERR_INPUT, 'pm_create: ndim must be 1, 2 or 3', ierr)
      return
    end if
    if (n_mesh < 4) then
      call raise_error(ERR_INPUT, 'pm_create: the mesh needs at least 4 points per dimension', ierr)
      return
    end if
    if (ndim >= 2 .and. n_mesh > 32768) then
      call raise_error(ERR_INPUT, 'pm_create: n_mesh > 32768 is not supported in 2D/3D', ierr)
      return
    end if
    if (.not. (box_size > 0.0_dp .and. ieee_is_finite(box_size))) then
      call raise_error(ERR_INPUT, 'pm_create: box_size must be positive and finite', ierr)
      return
    end if
    if (order /= 2 .and. order /= 4) then
      call raise_error(ERR_INPUT, 'pm_create: gradient_order must be 2 or 4', ierr)
      return
    end if
    kind_g = 0
    if (present(influence)) then
      if (influence == 'optimal') then
        kind_g = 1
      else if (influence /= 'discrete') then
        call raise_error(ERR_INPUT, "pm_create: influence must be 'discrete' or 'optimal'", ierr)
        return
      end if
    end if
    kind_a = 0
    if (present(assignment)) then
      if (assignment == 'tsc') then
        kind_a = 1
      else if (assignment /= 'cic') then
        call raise_error(ERR_INPUT, "pm_create: assignment must be 'cic' or 'tsc'", ierr)
        return
      end if
    end if
    if (kind_a == 1 .and. kind_g == 1) then
      call raise_error(ERR_INPUT, "pm_create: influence = 'optimal' is for CIC only", ierr)
      return
    end if

    call MPI_Comm_dup(dom%comm, pm%comm, e)
    if (e /= MPI_SUCCESS) then
      call raise_error(ERR_INTERNAL, 'pm_create: MPI_Comm_dup failed', ierr)
      return
    end if
    call MPI_Comm_rank(pm%comm, pm%rank, e)
    call MPI_Comm_size(pm%comm, pm%nranks, e)
    ! every rank must ask for the same mesh
    mine = [ndim, n_mesh, order, kind_g, kind_a]
    call MPI_Allreduce(mine, lo, 5, MPI_INTEGER, MPI_MIN, pm%comm, e)
    call MPI_Allreduce(mine, hi, 5, MPI_INTEGER, MPI_MAX, pm%comm, e)
    if (any(lo /= hi)) then
      call MPI_Comm_free(pm%comm, e)
      call raise_error(ERR_INPUT, 'pm_create: ranks disagree on ndim, n_mesh, gradient_order, influence or assignment', ierr)
      return
    end if

    pm%ndim = ndim
    pm%n = n_mesh
    pm%box = box_size
    pm%delta = box_size/real(n_mesh, dp)
    pm%inv_delta = real(n_mesh, dp)/box_size
    pm%rn = real(n_mesh, dp)
    pm%order = order
    pm%tsc = kind_a == 1
    pm%distributed = ndim >= 2
    select case (ndim)
    case (1)
      pm%nax = [n_mesh, 1, 1]
      pm%axis_of_dim = [1, 0, 0]
    case (2)
      pm%nax = [n_mesh, 1, n_mesh]
      pm%axis_of_dim = [1, 3, 0]
    case default
      pm%nax = [n_mesh, n_mesh, n_mesh]
      pm%axis_of_dim = [1, 2, 3]
    end select
    pm%n1pad = 2*(n_mesh/2 + 1)
    nn = n_mesh
    nh = n_mesh/2 + 1

    if (pm%distributed) then
      if (.not. fftw_mpi_ready) then
        call fftw_mpi_init()
        fftw_mpi_ready = .true.
      end if
      if (ndim == 2) then
        alloc_local = fftw_mpi_local_size_2d(nn, nh, int(pm%comm%MPI_VAL, c_int32_t), ln0, l0s)
      else
        alloc_local = fftw_mpi_local_size_3d(nn, nn, nh, int(pm%comm%MPI_VAL, c_int32_t), ln0, l0s)
      end if
      pm%nloc = int(ln0)
      pm%start = int(l0s)
      pm%ng = 2      ! the fused 2D interpolation reads 2 planes each side for either order
    else
      alloc_local = nh
      pm%nloc = 1
      pm%start = 0
      pm%ng = 0
    end if

    pm%buf = fftw_alloc_complex(int(max(alloc_local, 1_c_intptr_t), c_size_t))
    if (.not. c_associated(pm%buf)) then
      call MPI_Comm_free(pm%comm, e)
      call raise_error(ERR_INTERNAL, 'pm_create: fftw_alloc_complex failed', ierr)
      return
    end if
    call c_f_pointer(pm%buf, pm%r, [pm%n1pad, pm%nax(2), pm%nloc])
    call c_f_pointer(pm%buf, pm%c, [n_mesh/2 + 1, pm%nax(2), pm%nloc])
    pm%r = 0.0_dp

    select case (ndim)
    case (1)
      pm%plan_fwd = fftw_plan_dft_r2c_1d(int(n_mesh, c_int), pm%r, pm%c, FFTW_ESTIMATE)
      pm%plan_bwd = fftw_plan_dft_c2r_1d(int(n_mesh, c_int), pm%c, pm%r, FFTW_ESTIMATE)
    case (2)
      pm%plan_fwd = fftw_mpi_plan_dft_r2c_2d(nn, nn, pm%r, pm%c, int(pm%comm%MPI_VAL, c_int32_t), &
                                             FFTW_ESTIMATE)
      pm%plan_bwd = fftw_mpi_plan_dft_c2r_2d(nn, nn, pm%c, pm%r, int(pm%comm%MPI_VAL, c_int32_t), &
                                             FFTW_ESTIMATE)
    case default
      pm%plan_fwd = fftw_mpi_plan_dft_r2c_3d(nn, nn, nn, pm%r, pm%c, int(pm%comm%MPI_VAL, c_int32_t), &
                                             FFTW_ESTIMATE)
      pm%plan_bwd = fftw_mpi_plan_dft_c2r_3d(nn, nn, nn, pm%c, pm%r, int(pm%comm%MPI_VAL, c_int32_t), &
                                             FFTW_ESTIMATE)
    end select
    pm%ready = .true.     ! from here on pm_destroy releases everything
    if (.not. (c_associated(pm%plan_fwd) .and. c_associated(pm%plan_bwd))) then
      call pm_destroy(pm)
      call raise_error(ERR_INTERNAL, 'pm_create: FFTW could not create the plans', ierr)
      return
    end if

    ! slab layout of every rank and the owner of every plane of axis 3
    allocate(pm%nloc_all(0:pm%nranks - 1), pm%start_all(0:pm%nranks - 1))
    call MPI_Allgather(pm%nloc, 1, MPI_INTEGER, pm%nloc_all, 1, MPI_INTEGER, pm%comm, e)
    call MPI_Allgather(pm%start, 1, MPI_INTEGER, pm%start_all, 1, MPI_INTEGER, pm%comm, e)
    allocate(pm%owner(0:pm%nax(3) - 1))
    if (pm%distributed) then
      pm%owner = -1
      do k = 0, pm%nranks - 1
        do j = pm%start_all(k), pm%start_all(k) + pm%nloc_all(k) - 1
          pm%owner(j) = k
        end do
      end do
      if (any(pm%owner < 0) .or. sum(pm%nloc_all) /= n_mesh) then
        call pm_destroy(pm)
        call raise_error(ERR_INTERNAL, 'pm_create: the FFTW slabs do not cover the mesh', ierr)
        return
      end if
    else
      pm%owner = pm%rank
    end if

    allocate(pm%s2(0:n_mesh - 1), pm%ip1(n_mesh), pm%im1(n_mesh), pm%ip2(n_mesh), pm%im2(n_mesh))
    do j = 0, n_mesh - 1
      pm%s2(j) = sin(acos(-1.0_dp)*real(j, dp)/real(n_mesh, dp))**2
    end do
    do j = 1, n_mesh
      pm%ip1(j) = modulo(j, n_mesh) + 1
      pm%im1(j) = modulo(j - 2, n_mesh) + 1
      pm%ip2(j) = modulo(j + 1, n_mesh) + 1
      pm%im2(j) = modulo(j - 3, n_mesh) + 1
    end do
    allocate(pm%phi(pm%nax(1), pm%nax(2), 1 - pm%ng:pm%nloc + pm%ng))
    if (ndim == 2) then
      allocate(pm%accm(ndim, 1, 1, 0))   ! 2D interpolates the gradient from phi directly
    else
      allocate(pm%accm(ndim, pm%nax(1), pm%nax(2), pm%nloc))
    end if
    pm%phi = 0.0_dp
    pm%accm = 0.0_dp
    call build_ghost_plan(pm)
    if (kind_g == 1) then
      if (present(reference_sigma)) then
        call optimal_influence(pm, reference_sigma)
      else
        call optimal_influence(pm, 0.5_dp)
      end if
    end if
    pm%seconds = 0.0_dp
    pm%calls = 0
    pm%density_valid = .false.
    pm%potential_valid = .false.
  end subroutine pm_create

  !> Hockney & Eastwood's optimal influence function (Computer Simulation Using Particles,
  !> eq. 8-22) for CIC assignment and interpolation, this solver's finite-difference
  !> gradient D and as reference the force between two Gaussian clouds of width sig cells
  !> (S^2 = exp(-|kappa|^2 sig^2); sig = 0: point masses); per mode k (kappa_d = 2 pi n_d/N):
  !>   G(k) = -4 pi G Delta^2 sum_m U^2(k_m) (D.k_m) S^2(k_m)/|k_m|^2 / (|D|^2 [sum_m U^2(k_m)]^2),
  !> k_m = k + 2 pi m/Delta the aliases (|m_d| <= 2 in the numerator; the denominator's sum
  !> in closed form, prod_d (1 - 2/3 sin^2(pi n_d/N))), U = prod_d sinc^2(kappa_d/2).  It
  !> minimises the mean square force error over particle positions relative to the mesh.
  !> Where D = 0 (k = 0 and the Nyquist corners) the force vanishes anyway: the discrete
  !> -1/K^2 keeps the potential there (0 at k = 0).  Stored with FFTW's 1/N^ndim.
  subroutine optimal_influence(pm, sig)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: sig      !< reference cloud: Gaussian of this width in cells
    integer, parameter :: mmax = 2
    integer :: i, j, k, d, nd, nmode(3), m1, m2, m3, mlo(3), mhi(3)
    real(dp) :: twopi, dd(3), kap(3), num, den, d2, u2, k2, dk, x, norm, s
    twopi = 2.0_dp*acos(-1.0_dp)
    nd = pm%ndim
    allocate(pm%green(pm%n/2 + 1, pm%nax(2), pm%nloc))
    norm = -four_pi_g*pm%delta**2/real(pm%n, dp)**nd
    mlo = 0
    mhi = 0
    mlo(1:nd) = -mmax
    mhi(1:nd) = mmax
    do k = 1, pm%nloc
      do j = 1, pm%nax(2)
        do i = 1, pm%n/2 + 1
          nmode = 0
          nmode(1) = i - 1
          if (nd == 2) nmode(2) = pm%start + k - 1
          if (nd == 3) then
            nmode(2) = j - 1
            nmode(3) = pm%start + k - 1
          end if
          do d = 1, nd
            if (2*nmode(d) > pm%n) nmode(d) = nmode(d) - pm%n
          end do
          d2 = 0.0_dp
          den = 1.0_dp
          s = 0.0_dp
          dd = 0.0_dp
          do d = 1, nd
            x = twopi*real(nmode(d), dp)/real(pm%n, dp)
            if (pm%order == 4) then
              dd(d) = (8.0_dp*sin(x) - sin(2.0_dp*x))/6.0_dp
            else
              dd(d) = sin(x)
            end if
            d2 = d2 + dd(d)**2
            den = den*(1.0_dp - (2.0_dp/3.0_dp)*sin(0.5_dp*x)**2)
            s = s + sin(0.5_dp*x)**2
          end do
          if (all(nmode == 0)) then
            pm%green(i, j, k) = 0.0_dp
            cycle
          end if
          if (d2 < 1.0e-28_dp) then       ! no force at this mode: keep the discrete potential
            pm%green(i, j, k) = norm/(4.0_dp*s)
            cycle
          end if
          num = 0.0_dp
          do m3 = mlo(3), mhi(3)
            do m2 = mlo(2), mhi(2)
              do m1 = mlo(1), mhi(1)
                kap = 0.0_dp
                kap(1) = twopi*(real(nmode(1), dp)/real(pm%n, dp) + m1)
                if (nd >= 2) kap(2) = twopi*(real(nmode(2), dp)/real(pm%n, dp) + m2)
                if (nd >= 3) kap(3) = twopi*(real(nmode(3), dp)/real(pm%n, dp) + m3)
                u2 = 1.0_dp
                k2 = 0.0_dp
                dk = 0.0_dp
                do d = 1, nd
                  u2 = u2*sinc(0.5_dp*kap(d))**4
                  k2 = k2 + kap(d)**2
                  dk = dk + dd(d)*kap(d)
                end do
                if (k2 > 0.0_dp) num = num + u2*dk/k2*exp(-k2*sig**2)
              end do
            end do
          end do
          pm%green(i, j, k) = norm*num/(d2*den**2)
        end do
      end do
    end do
  contains
    real(dp) pure function sinc(y)
      real(dp), intent(in) :: y
      if (abs(y) < 1.0e-8_dp) then
        sinc = 1.0_dp
      else
        sinc = sin(y)/y
      end if
    end function sinc
  end subroutine optimal_influence

  !> Release plans, memory and the communicator.  Safe on a pm that was never created, and
  !> after MPI_Finalize (then the communicator and the MPI plans are left alone).
  subroutine pm_destroy(pm)
    type(pm_t), intent(inout) :: pm
    logical :: finalized
    integer :: e
    finalized = .false.
    if (pm%ready) call MPI_Finalized(finalized, e)
    if (pm%ready .and. .not. finalized) then
      if (c_associated(pm%plan_fwd)) call fftw_destroy_plan(pm%plan_fwd)
      if (c_associated(pm%plan_bwd)) call fftw_destroy_plan(pm%plan_bwd)
      call MPI_Comm_free(pm%comm, e)
    end if
    pm%plan_fwd = c_null_ptr
    pm%plan_bwd = c_null_ptr
    if (c_associated(pm%buf)) call fftw_free(pm%buf)
    pm%buf = c_null_ptr
    nullify(pm%r, pm%c)
    if (allocated(pm%nloc_all)) deallocate(pm%nloc_all)
    if (allocated(pm%start_all)) deallocate(pm%start_all)
    if (allocated(pm%owner)) deallocate(pm%owner)
    if (allocated(pm%phi)) deallocate(pm%phi)
    if (allocated(pm%accm)) deallocate(pm%accm)
    if (allocated(pm%s2)) deallocate(pm%s2, pm%ip1, pm%im1, pm%ip2, pm%im2)
    if (allocated(pm%green)) deallocate(pm%green)
    if (allocated(pm%gs_cnt)) deallocate(pm%gs_cnt, pm%gs_dsp, pm%gr_cnt, pm%gr_dsp)
    if (allocated(pm%gs_plane)) deallocate(pm%gs_plane)
    if (allocated(pm%gr_slot)) deallocate(pm%gr_slot)
    if (allocated(pm%gc_src)) deallocate(pm%gc_src, pm%gc_dst)
    if (allocated(pm%rt_dest)) deallocate(pm%rt_dest)
    if (allocated(pm%rt_sidx)) deallocate(pm%rt_sidx)
    if (allocated(pm%rt_scnt)) deallocate(pm%rt_scnt, pm%rt_rcnt, pm%rt_sdsp, pm%rt_rdsp)
    if (allocated(pm%rt_sbuf)) deallocate(pm%rt_sbuf)
    if (allocated(pm%rt_rbuf)) deallocate(pm%rt_rbuf)
    if (allocated(pm%rt_vbuf)) deallocate(pm%rt_vbuf)
    pm%rt_nsend = 0
    pm%rt_nrecv = 0
    pm%ready = .false.
    pm%tsc = .false.
    pm%density_valid = .false.
    pm%potential_valid = .false.
    pm%nloc = 0
    pm%start = 0
  end subroutine pm_destroy

  subroutine pm_timers_reset(pm)
    type(pm_t), intent(inout) :: pm
    pm%seconds = 0.0_dp
    pm%calls = 0
  end subroutine pm_timers_reset

  !> Number of mesh values of the full mesh, N^ndim.
  integer(i8) pure function pm_mesh_size(pm)
    type(pm_t), intent(in) :: pm
    pm_mesh_size = int(pm%n, i8)**pm%ndim
  end function pm_mesh_size

  !> Mean-subtracted comoving acceleration g~ = -grad Phi~ (and optionally Phi~) at the
  !> particles x(ndim, n) of mass m(n) that this rank holds.  Collective: every rank calls,
  !> with its own particles (possibly none); together the ranks hold each particle once.
  subroutine pm_accelerations(pm, x, m, acc, ierr, pot)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    real(dp), intent(out) :: acc(:, :)
    integer, intent(out) :: ierr
    real(dp), intent(out), optional :: pot(:)
    integer :: np, nv, nd, nr
    logical :: bad_shape

    np = size(m)
    bad_shape = size(acc, 1) /= pm%ndim .or. size(acc, 2) /= np
    if (present(pot)) bad_shape = bad_shape .or. size(pot) /= np
    call check_input(pm, x, m, bad_shape, 'pm_accelerations', ierr)
    if (ierr /= 0) return
    nv = pm%ndim + 1
    pm%calls = pm%calls + 1

    if (pm%distributed .and. pm%nranks > 1) then
      nd = pm%ndim
      call route_out(pm, x, m)
      nr = pm%rt_nrecv
      call deposit(pm, x, m)             ! this rank's planes of its own particles: no copy
      call deposit(pm, pm%rt_rbuf(1:nd, 1:nr), pm%rt_rbuf(nv, 1:nr), keep=.true.)
      call solve(pm)
      call ensure_buffer(pm%rt_vbuf, nv, nr)
      call interpolate(pm, x, acc, pot)  ! partial sums of this rank's planes, in place
      call interpolate(pm, pm%rt_rbuf(1:nd, 1:nr), pm%rt_vbuf(1:nd, 1:nr), pm%rt_vbuf(nv, 1:nr))
      call route_back(pm, acc, pot)
    else
      call deposit(pm, x, m)
      if (pm%nranks > 1) call sum_density(pm)
      call solve(pm)
      call interpolate(pm, x, acc, pot)    ! straight into the caller's arrays
    end if
  end subroutine pm_accelerations

  !> The CIC density only (left in the mesh buffer for pm_gather_mesh).  Collective.
  subroutine pm_density(pm, x, m, ierr)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    integer, intent(out) :: ierr
    integer :: nd, nr
    call check_input(pm, x, m, .false., 'pm_density', ierr)
    if (ierr /= 0) return
    if (pm%distributed .and. pm%nranks > 1) then
      nd = pm%ndim
      call route_out(pm, x, m)
      nr = pm%rt_nrecv
      call deposit(pm, x, m)
      call deposit(pm, pm%rt_rbuf(1:nd, 1:nr), pm%rt_rbuf(nd + 1, 1:nr), keep=.true.)
    else
      call deposit(pm, x, m)
      if (pm%nranks > 1) call sum_density(pm)
    end if
    pm%density_valid = .true.
  end subroutine pm_density

  !> The full mesh (density of the last pm_density, or potential of the last
  !> pm_accelerations) on every rank, x fastest: full(1 + i + N j + N^2 k) at (i, j, k) Delta.
  !> Collective; meant for tests and diagnostics (it holds N^ndim values on every rank).
  subroutine pm_gather_mesh(pm, which, full, ierr)
    type(pm_t), intent(inout) :: pm
    integer, intent(in) :: which
    real(dp), intent(out) :: full(:)
    integer, intent(out) :: ierr
    real(dp), allocatable :: mine(:, :, :)
    integer :: local_err, global_err, e, plane
    character(len=80) :: why

    ierr = 0
    if (.not. pm%ready) then
      call raise_error(ERR_STATE, 'pm_gather_mesh: the PM solver has not been created', ierr)
      return
    end if
    local_err = 0
    why = ''
    if (int(size(full), i8) /= pm_mesh_size(pm)) then
      local_err = ERR_INPUT
      why = 'the output array must hold N**ndim values'
    else if (which == PM_MESH_DENSITY) then
      if (.not. pm%density_valid) then
        local_err = ERR_STATE
        why = 'no density on the mesh (call pm_density first)'
      end if
    else if (which == PM_MESH_POTENTIAL) then
      if (.not. pm%potential_valid) then
        local_err = ERR_STATE
        why = 'no potential on the mesh (call pm_accelerations first)'
      end if
    else
      local_err = ERR_INPUT
      why = 'unknown mesh kind'
    end if
    call MPI_Allreduce(local_err, global_err, 1, MPI_INTEGER, MPI_MAX, pm%comm, e)
    if (global_err /= 0) then
      if (local_err /= 0) then
        call raise_error(local_err, 'pm_gather_mesh: '//trim(why), ierr)
      else
        call raise_error(global_err, 'pm_gather_mesh: bad request on another rank', ierr)
      end if
      return
    end if

    allocate(mine(pm%nax(1), pm%nax(2), pm%nloc))
    if (which == PM_MESH_DENSITY) then
      mine = pm%r(1:pm%nax(1), :, :)
    else
      mine = pm%phi(:, :, 1:pm%nloc)
    end if
    if (.not. pm%distributed) then
      full = reshape(mine, [size(full)])
    else
      plane = pm%nax(1)*pm%nax(2)
      call MPI_Allgatherv(mine, plane*pm%nloc, MPI_DOUBLE_PRECISION, full, plane*pm%nloc_all, &
                          plane*pm%start_all, MPI_DOUBLE_PRECISION, pm%comm, e)
    end if
  end subroutine pm_gather_mesh

  ! ----------------------------------------------------------------------- internals

  !> Collective validation: every rank returns the same ierr.
  subroutine check_input(pm, x, m, bad_shape, where, ierr)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    logical, intent(in) :: bad_shape
    character(len=*), intent(in) :: where
    integer, intent(out) :: ierr
    integer :: local_err, global_err, e
    character(len=80) :: why

    ierr = 0
    if (.not. pm%ready) then
      call raise_error(ERR_STATE, where//': the PM solver has not been created', ierr)
      return
    end if
    local_err = 0
    why = ''
    if (size(x, 1) /= pm%ndim .or. size(x, 2) /= size(m) .or. bad_shape) then
      local_err = ERR_INPUT
      why = 'array shapes do not match (x(ndim, n), m(n), acc(ndim, n))'
    else if (int(size(m), i8)*2*(pm%ndim + 1) > int(huge(1), i8)) then
      local_err = ERR_INPUT
      why = 'too many particles on one rank for the MPI counts'
    else
      call scan_particles(x, m, 1.0e12_dp*pm%box, local_err, why)
    end if
    call MPI_Allreduce(local_err, global_err, 1, MPI_INTEGER, MPI_MAX, pm%comm, e)
    if (global_err /= 0) then
      if (local_err /= 0) then
        call raise_error(local_err, where//': '//trim(why), ierr)
      else
        call raise_error(global_err, where//': invalid input on another rank', ierr)
      end if
    end if
  end subroutine check_input

  !> Non-finite positions or masses, or positions beyond `far` (one pass, no temporaries).
  subroutine scan_particles(x, m, far, local_err, why)
    real(dp), intent(in) :: x(:, :), m(:), far
    integer, intent(inout) :: local_err
    character(len=*), intent(inout) :: why
    integer :: p, d
    logical :: bad_x, bad_m, bad_far
    bad_x = .false.
    bad_m = .false.
    bad_far = .false.
    do p = 1, size(m)
      do d = 1, size(x, 1)
        bad_x = bad_x .or. .not. ieee_is_finite(x(d, p))
        bad_far = bad_far .or. abs(x(d, p)) > far
      end do
      bad_m = bad_m .or. .not. ieee_is_finite(m(p))
    end do
    if (bad_x) then
      local_err = ERR_STATE
      why = 'a particle position is not finite'
    else if (bad_m) then
      local_err = ERR_STATE
      why = 'a particle mass is not finite'
    else if (bad_far) then
      local_err = ERR_STATE
      why = 'a particle position is absurdly far outside the box'
    end if
  end subroutine scan_particles

  !> Cell of a coordinate: s = x/Delta (as x (1/Delta)), i0 = floor(s) mod N (0-based),
  !> f = s - floor(s).  The single definition used by the routing and by both CIC kernels
  !> (they must agree).  Small enough to be inlined; the rare periodic wrap is out of line.
  pure subroutine cell_of(pm, xd, i0, f)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: xd
    integer, intent(out) :: i0
    real(dp), intent(out) :: f
    real(dp) :: s, fl
    s = xd*pm%inv_delta
    if (s >= 0.0_dp .and. s < pm%rn) then  ! inside the box: floor = truncation
      i0 = int(s)
      f = s - real(i0, dp)
    else
      fl = aint(s)
      if (fl > s) fl = fl - 1.0_dp        ! floor in real arithmetic (no integer overflow)
      f = s - fl
      call wrap_cell(pm, fl, i0)
    end if
  end subroutine cell_of

  !> Outside [0, L): the periodic image of cell fl (|x| <= 1e12 L).
  pure subroutine wrap_cell(pm, fl, i0)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: fl
    integer, intent(out) :: i0
    i0 = int(modulo(fl, pm%rn))
    if (i0 >= pm%n .or. i0 < 0) i0 = 0    ! guard against modulo rounding
  end subroutine wrap_cell

  !> cell_of for the particles p0 .. p0+nb-1 of x, dimension by dimension: the same
  !> numbers, in a loop the compiler can vectorise (the rare wrap is redone by cell_of).
  subroutine block_cells(pm, x, p0, nb, ic, fc)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    integer, intent(in) :: p0, nb
    integer, intent(out) :: ic(blk, 3)
    real(dp), intent(out) :: fc(blk, 3)
    real(dp) :: s, top, rn, inv, smin, smax
    integer :: d, q
    rn = pm%rn
    inv = pm%inv_delta
    top = rn - 0.5_dp               ! clamp for the conversion only: in range, int(s) = floor(s)
    do d = 1, pm%ndim
      smin = 0.0_dp                 ! min/max reductions (not a logical or): the loop vectorises
      smax = 0.0_dp
      do q = 1, nb
        s = x(d, p0 + q - 1)*inv
        smin = min(smin, s)
        smax = max(smax, s)
        ic(q, d) = int(min(max(s, 0.0_dp), top))
        fc(q, d) = s - real(ic(q, d), dp)
      end do
      if (smin < 0.0_dp .or. smax >= rn) then
        do q = 1, nb
          call cell_of(pm, x(d, p0 + q - 1), ic(q, d), fc(q, d))
        end do
      end if
    end do
  end subroutine block_cells

  !> CIC density rho~ = sum m w / Delta^ndim into this rank's planes (axis 3; all in 1D).
  !> keep: add to the mesh instead of starting from zero.
  subroutine deposit(pm, x, m, keep)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    logical, intent(in), optional :: keep
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, j0, j1, k0, k1, kl0, kl1, n
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, gz, wm, inv_vol, t0
    t0 = MPI_Wtime()
    pm%density_valid = .false.
    if (.not. present(keep)) then
      pm%r = 0.0_dp
    else if (.not. keep) then
      pm%r = 0.0_dp
    end if
    n = pm%n
    inv_vol = pm%inv_delta**pm%ndim
    if (pm%tsc) then
      call deposit_tsc(pm, x, m, inv_vol, pm%r)
      pm%seconds(PM_PH_ASSIGN) = pm%seconds(PM_PH_ASSIGN) + (MPI_Wtime() - t0)
      return
    end if
    associate (r => pm%r)
      select case (pm%ndim)
      case (1)
        do p0 = 1, size(m), blk
          nb = min(blk, size(m) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            wm = m(p)*inv_vol
            r(i0 + 1, 1, 1) = r(i0 + 1, 1, 1) + (1.0_dp - fx)*wm
            r(i1 + 1, 1, 1) = r(i1 + 1, 1, 1) + fx*wm
          end do
        end do
      case (2)
        call deposit_2d(pm, x, m, inv_vol, r)
      case default
        call deposit_3d(pm, x, m, inv_vol, r)
      end select
    end associate
    pm%seconds(PM_PH_ASSIGN) = pm%seconds(PM_PH_ASSIGN) + (MPI_Wtime() - t0)
  end subroutine deposit

  !> 2D CIC deposit, as deposit_3d (linear mesh r(0:), rows of n1pad).
  subroutine deposit_2d(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: oi, ok, row
    real(dp) :: fc(blk, 3), fx, fz, gx, wm, wz
    n = pm%n
    nloc = pm%nloc
    row = pm%n1pad
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 2) - pm%start + 1
        k1 = ic(q, 2) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        fx = fc(q, 1)
        fz = fc(q, 2)
        oi = 1
        if (ic(q, 1) == n - 1) oi = 1 - n
        wm = m(p)*inv_vol
        gx = 1.0_dp - fx
        if (kl0 >= 1 .and. kl0 <= nloc) then
          ok = ic(q, 1) + row*(kl0 - 1)
          wz = (1.0_dp - fz)*wm
          r(ok) = r(ok) + gx*wz
          r(ok + oi) = r(ok + oi) + fx*wz
        end if
        if (kl1 >= 1 .and. kl1 <= nloc) then
          ok = ic(q, 1) + row*(kl1 - 1)
          wz = fz*wm
          r(ok) = r(ok) + gx*wz
          r(ok + oi) = r(ok + oi) + fx*wz
        end if
      end do
    end do
  end subroutine deposit_2d

  !> 3D CIC deposit into this rank's planes, addressing the mesh as one linear array
  !> (r(0:), first axis padded to n1pad): one base index per particle and constant corner
  !> offsets, the weights factorised (x y products once, then times each plane's weight).
  subroutine deposit_3d(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: b, oi, oj, ok, row, plane
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, wm, w00, w10, w01, w11, wz
    logical :: in0, in1
    n = pm%n
    nloc = pm%nloc
    row = pm%n1pad
    plane = row*pm%nax(2)
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 3) - pm%start + 1
        k1 = ic(q, 3) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        in0 = kl0 >= 1 .and. kl0 <= nloc
        in1 = kl1 >= 1 .and. kl1 <= nloc
        if (.not. (in0 .or. in1)) cycle
        fx = fc(q, 1)
        fy = fc(q, 2)
        fz = fc(q, 3)
        oi = 1
        if (ic(q, 1) == n - 1) oi = 1 - n
        oj = row
        if (ic(q, 2) == n - 1) oj = row*(1 - n)
        wm = m(p)*inv_vol
        gx = 1.0_dp - fx
        gy = (1.0_dp - fy)*wm
        fy = fy*wm
        w00 = gx*gy
        w10 = fx*gy
        w01 = gx*fy
        w11 = fx*fy
        b = ic(q, 1) + row*ic(q, 2)
        if (in0) then
          ok = b + plane*(kl0 - 1)
          wz = 1.0_dp - fz
          r(ok) = r(ok) + w00*wz
          r(ok + oi) = r(ok + oi) + w10*wz
          r(ok + oj) = r(ok + oj) + w01*wz
          r(ok + oi + oj) = r(ok + oi + oj) + w11*wz
        end if
        if (in1) then
          ok = b + plane*(kl1 - 1)
          r(ok) = r(ok) + w00*fz
          r(ok + oi) = r(ok + oi) + w10*fz
          r(ok + oj) = r(ok + oj) + w01*fz
          r(ok + oi + oj) = r(ok + oi + oj) + w11*fz
        end if
      end do
    end do
  end subroutine deposit_3d

  !> 1D: add the ranks' full-mesh densities.
  subroutine sum_density(pm)
    type(pm_t), intent(inout) :: pm
    integer :: e
    real(dp) :: t0
    t0 = MPI_Wtime()
    call MPI_Allreduce(MPI_IN_PLACE, pm%r, size(pm%r), MPI_DOUBLE_PRECISION, MPI_SUM, pm%comm, e)
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine sum_density

  !> Density in pm%r -> potential in pm%phi (with ghost planes) -> acceleration in pm%accm.
  subroutine solve(pm)
    type(pm_t), intent(inout) :: pm
    real(dp) :: t0, norm, s3, s23
    integer :: i, j, k, nh
    logical :: three_d

    t0 = MPI_Wtime()
    if (pm%distributed) then
      call fftw_mpi_execute_dft_r2c(pm%plan_fwd, pm%r, pm%c)
    else
      call fftw_execute_dft_r2c(pm%plan_fwd, pm%r, pm%c)
    end if
    pm%seconds(PM_PH_FFT) = pm%seconds(PM_PH_FFT) + (MPI_Wtime() - t0)

    ! Phi_k = -4 pi G rho_k / K^2, K^2 = (4/Delta^2) sum sin^2(pi n_d/N); FFTW's 1/N^ndim here
    t0 = MPI_Wtime()
    nh = pm%n/2 + 1
    three_d = pm%ndim == 3
    norm = -four_pi_g*pm%delta**2/(4.0_dp*real(pm%n, dp)**pm%ndim)
    if (allocated(pm%green)) then
      pm%c = pm%c*pm%green
    else
    do k = 1, pm%nloc
      s3 = 0.0_dp
      if (pm%distributed) s3 = pm%s2(pm%start + k - 1)
      do j = 1, pm%nax(2)
        s23 = s3
        if (three_d) s23 = s23 + pm%s2(j - 1)
        if (s23 > 0.0_dp) then
          pm%c(1, j, k) = pm%c(1, j, k)*(norm/s23)
        else
          pm%c(1, j, k) = (0.0_dp, 0.0_dp)     ! k = 0: mean subtraction
        end if
        do i = 2, nh                           ! sin^2 > 0: no zero divisor
          pm%c(i, j, k) = pm%c(i, j, k)*(norm/(pm%s2(i - 1) + s23))
        end do
      end do
    end do
    end if
    pm%seconds(PM_PH_GREEN) = pm%seconds(PM_PH_GREEN) + (MPI_Wtime() - t0)

    t0 = MPI_Wtime()
    if (pm%distributed) then
      call fftw_mpi_execute_dft_c2r(pm%plan_bwd, pm%c, pm%r)
    else
      call fftw_execute_dft_c2r(pm%plan_bwd, pm%c, pm%r)
    end if
    pm%seconds(PM_PH_FFT) = pm%seconds(PM_PH_FFT) + (MPI_Wtime() - t0)

    t0 = MPI_Wtime()
    pm%phi(:, :, 1:pm%nloc) = pm%r(1:pm%nax(1), :, :)
    pm%density_valid = .false.
    pm%seconds(PM_PH_GREEN) = pm%seconds(PM_PH_GREEN) + (MPI_Wtime() - t0)
    call exchange_ghosts(pm)
    t0 = MPI_Wtime()
    if (pm%ndim /= 2) call gradient(pm)
    pm%potential_valid = .true.
    pm%seconds(PM_PH_GREEN) = pm%seconds(PM_PH_GREEN) + (MPI_Wtime() - t0)
  end subroutine solve

  !> accm(1:ndim) = -grad phi by 2- or 4-point central differences (periodic in axes 1 and
  !> 2, ghost planes along axis 3): one contiguous record per mesh point for the
  !> interpolation.  Along axis 1 the interior points are differenced
  !> directly (vectorisable), the two at each end through the periodic index tables.
  subroutine gradient(pm)
    type(pm_t), intent(inout) :: pm
    integer :: i, j, k, jp1, jm1, jp2, jm2, n1, ilo, ihi
    real(dp) :: c1, c2
    if (pm%order == 4) then
      c1 = -8.0_dp/(12.0_dp*pm%delta)
      c2 = 1.0_dp/(12.0_dp*pm%delta)
    else
      c1 = -1.0_dp/(2.0_dp*pm%delta)
      c2 = 0.0_dp
    end if
    n1 = pm%nax(1)
    ilo = 3                       ! i-2 >= 1 and i+2 <= n1 in [ilo, ihi]
    ihi = n1 - 2
    jp1 = 1
    jm1 = 1
    jp2 = 1
    jm2 = 1
    associate (phi => pm%phi, ip1 => pm%ip1, im1 => pm%im1, ip2 => pm%ip2, im2 => pm%im2)
      do k = 1, pm%nloc
        do j = 1, pm%nax(2)
          if (pm%ndim == 3) then
            jp1 = ip1(j); jm1 = im1(j); jp2 = ip2(j); jm2 = im2(j)
          end if
          do i = 1, min(ilo - 1, n1)
            pm%accm(1, i, j, k) = c1*(phi(ip1(i), j, k) - phi(im1(i), j, k)) &
                                  + c2*(phi(ip2(i), j, k) - phi(im2(i), j, k))
          end do
          do i = ilo, ihi
            pm%accm(1, i, j, k) = c1*(phi(i + 1, j, k) - phi(i - 1, j, k)) &
                                  + c2*(phi(i + 2, j, k) - phi(i - 2, j, k))
          end do
          do i = max(ihi + 1, ilo), n1
            pm%accm(1, i, j, k) = c1*(phi(ip1(i), j, k) - phi(im1(i), j, k)) &
                                  + c2*(phi(ip2(i), j, k) - phi(im2(i), j, k))
          end do
          if (pm%ndim == 3) then
            do i = 1, n1
              pm%accm(2, i, j, k) = c1*(phi(i, jp1, k) - phi(i, jm1, k)) &
                                    + c2*(phi(i, jp2, k) - phi(i, jm2, k))
            end do
          end if
          if (pm%distributed) then
            if (pm%order == 4) then
              do i = 1, n1
                pm%accm(pm%ndim, i, j, k) = c1*(phi(i, j, k + 1) - phi(i, j, k - 1)) &
                                            + c2*(phi(i, j, k + 2) - phi(i, j, k - 2))
              end do
            else
              do i = 1, n1
                pm%accm(pm%ndim, i, j, k) = c1*(phi(i, j, k + 1) - phi(i, j, k - 1))
              end do
            end if
          end if
        end do
      end do
    end associate
  end subroutine gradient

  !> acc(1:ndim, p) = CIC-interpolated mesh acceleration and pot(p) = potential, from this
  !> rank's planes only (a partial sum when the cloud straddles a slab edge).  Each plane's
  !> contribution is summed separately and then added, so the grouping of the floating-point
  !> sums is the same on any number of ranks.
  subroutine interpolate(pm, x, acc, pot)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, j0, j1, k0, k1, kl0, kl1, n, nloc
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, gz, t0, w00, w10, w01, w11
    real(dp) :: v0(4), v1(4)
    logical :: want_pot
    t0 = MPI_Wtime()
    n = pm%n
    nloc = pm%nloc
    want_pot = present(pot)
    if (pm%tsc) then
      if (pm%ndim == 2) then
        call interp_tsc_2d(pm, x, acc, pot)
      else
        call interp_tsc(pm, x, acc, pot)
      end if
      pm%seconds(PM_PH_INTERP) = pm%seconds(PM_PH_INTERP) + (MPI_Wtime() - t0)
      return
    end if
    associate (a => pm%accm, phi => pm%phi)
      select case (pm%ndim)
      case (1)
        do p0 = 1, size(x, 2), blk
          nb = min(blk, size(x, 2) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            gx = 1.0_dp - fx
            acc(1, p) = gx*a(1, i0 + 1, 1, 1) + fx*a(1, i1 + 1, 1, 1)
            if (want_pot) pot(p) = gx*phi(i0 + 1, 1, 1) + fx*phi(i1 + 1, 1, 1)
          end do
        end do
      case (2)
        call interp_2d(pm, x, acc, pot)
      case default
        if (want_pot) then
          call interp_3d_pot(pm, x, acc, pot)
        else
          call interp_3d(pm, x, acc, pm%accm)
        end if
      end select
    end associate
    pm%seconds(PM_PH_INTERP) = pm%seconds(PM_PH_INTERP) + (MPI_Wtime() - t0)
  end subroutine interpolate

  !> 2D: the finite-difference gradient of the potential interpolated straight to the
  !> particles (no acceleration mesh: with one particle per several cells, writing and
  !> re-reading it cost more than the extra stencil arithmetic).  Per plane c of the cloud
  !> (this rank's planes only), v_c = w_c [(1-f) D phi(i0, c) + f D phi(i1, c)] with D the
  !> 2- or 4-point difference along x (periodic) and along the slab axis (ghost planes);
  !> acc = v_k0 + v_k1, the same grouping on any number of ranks.
  subroutine interp_2d(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1, i0, i1, im2, im1, ip2, ip3, kk
    real(dp) :: fc(blk, 3), fx, fz, gx, c1, c2, w, ax, az, sx(2), sz(2), sp(2)
    logical :: want_pot, inside(2)
    n = pm%n
    nloc = pm%nloc
    want_pot = present(pot)
    if (pm%order == 4) then
      c1 = -8.0_dp/(12.0_dp*pm%delta)
      c2 = 1.0_dp/(12.0_dp*pm%delta)
    else
      c1 = -1.0_dp/(2.0_dp*pm%delta)
      c2 = 0.0_dp
    end if
    associate (phi => pm%phi)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          kl0 = ic(q, 2) - pm%start + 1
          k1 = ic(q, 2) + 1
          if (k1 == n) k1 = 0
          kl1 = k1 - pm%start + 1
          inside(1) = kl0 >= 1 .and. kl0 <= nloc
          inside(2) = kl1 >= 1 .and. kl1 <= nloc
          fx = fc(q, 1)
          fz = fc(q, 2)
          gx = 1.0_dp - fx
          i0 = ic(q, 1) + 1                     ! 1-based
          if (i0 >= 3 .and. i0 <= n - 3) then   ! i0-2 .. i0+3 inside: no wrap
            im2 = i0 - 2; im1 = i0 - 1; i1 = i0 + 1; ip2 = i0 + 2; ip3 = i0 + 3
          else
            im2 = pm%im2(i0); im1 = pm%im1(i0); i1 = pm%ip1(i0); ip2 = pm%ip2(i0); ip3 = pm%ip2(i1)
          end if
          sx = 0.0_dp
          sz = 0.0_dp
          sp = 0.0_dp
          if (inside(1)) then
            kk = kl0
            w = 1.0_dp - fz
            ax = gx*(c1*(phi(i1, 1, kk) - phi(im1, 1, kk)) + c2*(phi(ip2, 1, kk) - phi(im2, 1, kk))) &
                 + fx*(c1*(phi(ip2, 1, kk) - phi(i0, 1, kk)) + c2*(phi(ip3, 1, kk) - phi(im1, 1, kk)))
            az = gx*(c1*(phi(i0, 1, kk + 1) - phi(i0, 1, kk - 1)) + c2*(phi(i0, 1, kk + 2) - phi(i0, 1, kk - 2))) &
                 + fx*(c1*(phi(i1, 1, kk + 1) - phi(i1, 1, kk - 1)) + c2*(phi(i1, 1, kk + 2) - phi(i1, 1, kk - 2)))
            sx(1) = w*ax
            sz(1) = w*az
            if (want_pot) sp(1) = w*(gx*phi(i0, 1, kk) + fx*phi(i1, 1, kk))
          end if
          if (inside(2)) then
            kk = kl1
            w = fz
            ax = gx*(c1*(phi(i1, 1, kk) - phi(im1, 1, kk)) + c2*(phi(ip2, 1, kk) - phi(im2, 1, kk))) &
                 + fx*(c1*(phi(ip2, 1, kk) - phi(i0, 1, kk)) + c2*(phi(ip3, 1, kk) - phi(im1, 1, kk)))
            az = gx*(c1*(phi(i0, 1, kk + 1) - phi(i0, 1, kk - 1)) + c2*(phi(i0, 1, kk + 2) - phi(i0, 1, kk - 2))) &
                 + fx*(c1*(phi(i1, 1, kk + 1) - phi(i1, 1, kk - 1)) + c2*(phi(i1, 1, kk + 2) - phi(i1, 1, kk - 2)))
            sx(2) = w*ax
            sz(2) = w*az
            if (want_pot) sp(2) = w*(gx*phi(i0, 1, kk) + fx*phi(i1, 1, kk))
          end if
          acc(1, p) = sx(1) + sx(2)
          acc(2, p) = sz(1) + sz(2)
          if (want_pot) pot(p) = sp(1) + sp(2)
        end do
      end do
    end associate
  end subroutine interp_2d

  !> 3D CIC interpolation of the acceleration mesh (no potential): plane by plane partial
  !> sums (see interpolate), the mesh addressed linearly (a(0:), three doubles per point)
  !> with one base index per particle and constant corner offsets.
  subroutine interp_3d(pm, x, acc, a)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(in) :: a(0:*)
    integer :: p, p0, q, nb, ic(blk, 3), n, nloc, kl0, kl1, k1
    integer(i8) :: b, oi, oj, ok, row, plane
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, w00, w10, w01, w11, wz, ax, ay, az, bx, by, bz
    n = pm%n
    nloc = pm%nloc
    row = 3_i8*n
    plane = row*pm%nax(2)
    do p0 = 1, size(x, 2), blk
      nb = min(blk, size(x, 2) - p0 + 1)
      call block_cells(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        kl0 = ic(q, 3) - pm%start + 1
        k1 = ic(q, 3) + 1
        if (k1 == n) k1 = 0
        kl1 = k1 - pm%start + 1
        fx = fc(q, 1)
        fy = fc(q, 2)
        fz = fc(q, 3)
        oi = 3
        if (ic(q, 1) == n - 1) oi = 3_i8*(1 - n)
        oj = row
        if (ic(q, 2) == n - 1) oj = row*(1 - n)
        gx = 1.0_dp - fx
        gy = 1.0_dp - fy
        w00 = gx*gy
        w10 = fx*gy
        w01 = gx*fy
        w11 = fx*fy
        b = 3_i8*ic(q, 1) + row*ic(q, 2)
        ax = 0.0_dp; ay = 0.0_dp; az = 0.0_dp
        bx = 0.0_dp; by = 0.0_dp; bz = 0.0_dp
        if (kl0 >= 1 .and. kl0 <= nloc) then
          ok = b + plane*(kl0 - 1)
          wz = 1.0_dp - fz
          ax = (w00*wz)*a(ok) + (w10*wz)*a(ok + oi) + (w01*wz)*a(ok + oj) + (w11*wz)*a(ok + oi + oj)
          ay = (w00*wz)*a(ok + 1) + (w10*wz)*a(ok + oi + 1) + (w01*wz)*a(ok + oj + 1) &
               + (w11*wz)*a(ok + oi + oj + 1)
          az = (w00*wz)*a(ok + 2) + (w10*wz)*a(ok + oi + 2) + (w01*wz)*a(ok + oj + 2) &
               + (w11*wz)*a(ok + oi + oj + 2)
        end if
        if (kl1 >= 1 .and. kl1 <= nloc) then
          ok = b + plane*(kl1 - 1)
          bx = (w00*fz)*a(ok) + (w10*fz)*a(ok + oi) + (w01*fz)*a(ok + oj) + (w11*fz)*a(ok + oi + oj)
          by = (w00*fz)*a(ok + 1) + (w10*fz)*a(ok + oi + 1) + (w01*fz)*a(ok + oj + 1) &
               + (w11*fz)*a(ok + oi + oj + 1)
          bz = (w00*fz)*a(ok + 2) + (w10*fz)*a(ok + oi + 2) + (w01*fz)*a(ok + oj + 2) &
               + (w11*fz)*a(ok + oi + oj + 2)
        end if
        acc(1, p) = ax + bx
        acc(2, p) = ay + by
        acc(3, p) = az + bz
      end do
    end do
  end subroutine interp_3d

  !> 3D CIC interpolation of the acceleration and the potential.
  subroutine interp_3d_pot(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :), pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), i0, i1, j0, j1, k0, k1, kl0, kl1, n, nloc
    real(dp) :: fc(blk, 3), fx, fy, fz, gx, gy, gz, w00, w10, w01, w11
    real(dp) :: v0(4), v1(4)
    logical, parameter :: want_pot = .true.
    n = pm%n
    nloc = pm%nloc
    associate (a => pm%accm, phi => pm%phi)
        do p0 = 1, size(x, 2), blk
          nb = min(blk, size(x, 2) - p0 + 1)
          call block_cells(pm, x, p0, nb, ic, fc)
          do q = 1, nb
            p = p0 + q - 1
            i0 = ic(q, 1)
            fx = fc(q, 1)
            j0 = ic(q, 2)
            fy = fc(q, 2)
            k0 = ic(q, 3)
            fz = fc(q, 3)
            i1 = i0 + 1
            if (i1 == n) i1 = 0
            j1 = j0 + 1
            if (j1 == n) j1 = 0
            k1 = k0 + 1
            if (k1 == n) k1 = 0
            kl0 = k0 - pm%start + 1
            kl1 = k1 - pm%start + 1
            gx = 1.0_dp - fx
            gy = 1.0_dp - fy
            gz = 1.0_dp - fz
            v0 = 0.0_dp
            v1 = 0.0_dp
            if (kl0 >= 1 .and. kl0 <= nloc) then
              w00 = gx*gy*gz
              w10 = fx*gy*gz
              w01 = gx*fy*gz
              w11 = fx*fy*gz
              v0(1:3) = w00*a(:, i0 + 1, j0 + 1, kl0) + w10*a(:, i1 + 1, j0 + 1, kl0) &
                        + w01*a(:, i0 + 1, j1 + 1, kl0) + w11*a(:, i1 + 1, j1 + 1, kl0)
              if (want_pot) v0(4) = w00*phi(i0 + 1, j0 + 1, kl0) + w10*phi(i1 + 1, j0 + 1, kl0) &
                                    + w01*phi(i0 + 1, j1 + 1, kl0) + w11*phi(i1 + 1, j1 + 1, kl0)
            end if
            if (kl1 >= 1 .and. kl1 <= nloc) then
              w00 = gx*gy*fz
              w10 = fx*gy*fz
              w01 = gx*fy*fz
              w11 = fx*fy*fz
              v1(1:3) = w00*a(:, i0 + 1, j0 + 1, kl1) + w10*a(:, i1 + 1, j0 + 1, kl1) &
                        + w01*a(:, i0 + 1, j1 + 1, kl1) + w11*a(:, i1 + 1, j1 + 1, kl1)
              if (want_pot) v1(4) = w00*phi(i0 + 1, j0 + 1, kl1) + w10*phi(i1 + 1, j0 + 1, kl1) &
                                    + w01*phi(i0 + 1, j1 + 1, kl1) + w11*phi(i1 + 1, j1 + 1, kl1)
            end if
            acc(1, p) = v0(1) + v1(1)
            acc(2, p) = v0(2) + v1(2)
            acc(3, p) = v0(3) + v1(3)
            if (want_pot) pot(p) = v0(4) + v1(4)
          end do
        end do
    end associate
  end subroutine interp_3d_pot

  ! ------------------------------------------------------------------ TSC (assignment = 'tsc')
  ! Triangular-shaped cloud (Hockney & Eastwood 5-3): a particle at s = x/Delta has the nearest
  ! mesh point i0 = nint(s) (mod N) and d = s - i0 in [-1/2, 1/2); with f = d + 1/2 in [0, 1)
  ! the weights of the points i0-1, i0, i0+1 are (1-f)^2/2, 3/4 - d^2, f^2/2 per dimension
  ! (window sinc^3(k Delta/2)).  Deposit and interpolation use the same numbers, so momentum
  ! is conserved to round-off.  Along the slab axis a cloud touches the three planes
  ! i0-1 .. i0+1; each rank deposits into and interpolates from its own planes only (route_out
  ! sends the particle to every other owner of one of them), plane by plane as CIC.

  !> TSC cell of a coordinate: s = x/Delta + 1/2, i0 = floor(s) mod N (the nearest mesh
  !> point, 0-based), f = s - floor(s).  The single definition of the routing and both kernels.
  pure subroutine cell_of_tsc(pm, xd, i0, f)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: xd
    integer, intent(out) :: i0
    real(dp), intent(out) :: f
    real(dp) :: s, fl
    s = xd*pm%inv_delta + 0.5_dp
    if (s >= 0.0_dp .and. s < pm%rn) then
      i0 = int(s)
      f = s - real(i0, dp)
    else
      fl = aint(s)
      if (fl > s) fl = fl - 1.0_dp
      f = s - fl
      call wrap_cell(pm, fl, i0)
    end if
  end subroutine cell_of_tsc

  !> cell_of_tsc for the particles p0 .. p0+nb-1 (as block_cells).
  subroutine block_cells_tsc(pm, x, p0, nb, ic, fc)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    integer, intent(in) :: p0, nb
    integer, intent(out) :: ic(blk, 3)
    real(dp), intent(out) :: fc(blk, 3)
    real(dp) :: s, top, rn, inv, smin, smax
    integer :: d, q
    rn = pm%rn
    inv = pm%inv_delta
    top = rn - 0.5_dp
    do d = 1, pm%ndim
      smin = 0.0_dp
      smax = 0.0_dp
      do q = 1, nb
        s = x(d, p0 + q - 1)*inv + 0.5_dp
        smin = min(smin, s)
        smax = max(smax, s)
        ic(q, d) = int(min(max(s, 0.0_dp), top))
        fc(q, d) = s - real(ic(q, d), dp)
      end do
      if (smin < 0.0_dp .or. smax >= rn) then
        do q = 1, nb
          call cell_of_tsc(pm, x(d, p0 + q - 1), ic(q, d), fc(q, d))
        end do
      end if
    end do
  end subroutine block_cells_tsc

  !> The three mesh points (1-based, periodic) and TSC weights of one coordinate.
  pure subroutine tsc_axis(n, i0, f, idx, w)
    integer, intent(in) :: n, i0
    real(dp), intent(in) :: f
    integer, intent(out) :: idx(3)
    real(dp), intent(out) :: w(3)
    idx(2) = i0 + 1
    idx(1) = i0
    if (idx(1) == 0) idx(1) = n
    idx(3) = i0 + 2
    if (idx(3) > n) idx(3) = 1
    w(1) = 0.5_dp*(1.0_dp - f)**2
    w(2) = 0.75_dp - (f - 0.5_dp)**2
    w(3) = 0.5_dp*f*f
  end subroutine tsc_axis

  !> The (up to) three planes of axis 3 of a TSC cloud: local indices kl(1:nz), weights wz;
  !> kl = 0 where the plane is not this rank's.  1D: one plane of weight 1.
  pure subroutine tsc_planes(pm, k0, f, nz, kl, wz)
    type(pm_t), intent(in) :: pm
    integer, intent(in) :: k0
    real(dp), intent(in) :: f
    integer, intent(out) :: nz, kl(3)
    real(dp), intent(out) :: wz(3)
    integer :: c
    if (.not. pm%distributed) then
      nz = 1
      kl = 1
      wz = [1.0_dp, 0.0_dp, 0.0_dp]
      return
    end if
    nz = 3
    call tsc_axis(pm%n, k0, f, kl, wz)
    do c = 1, 3
      kl(c) = kl(c) - pm%start          ! global 1-based -> local
      if (kl(c) < 1 .or. kl(c) > pm%nloc) kl(c) = 0
    end do
  end subroutine tsc_planes

  !> TSC density into this rank's planes (all dimensions).
  subroutine deposit_tsc(pm, x, m, inv_vol, r)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :), m(:), inv_vol
    real(dp), intent(inout) :: r(:, :, :)
    integer :: p, p0, q, nb, ic(blk, 3), n, nd, ny, nz, c, j, ix(3), iy(3), kl(3)
    real(dp) :: fc(blk, 3), wx(3), wy(3), wz(3), wm, wjz
    n = pm%n
    nd = pm%ndim
    ny = 1
    iy = 1
    wy = [1.0_dp, 0.0_dp, 0.0_dp]
    if (nd == 3) ny = 3
    do p0 = 1, size(m), blk
      nb = min(blk, size(m) - p0 + 1)
      call block_cells_tsc(pm, x, p0, nb, ic, fc)
      do q = 1, nb
        p = p0 + q - 1
        call tsc_planes(pm, ic(q, nd), fc(q, nd), nz, kl, wz)
        if (all(kl(1:nz) == 0)) cycle
        call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
        if (nd == 3) call tsc_axis(n, ic(q, 2), fc(q, 2), iy, wy)
        wm = m(p)*inv_vol
        do c = 1, nz
          if (kl(c) == 0) cycle
          do j = 1, ny
            wjz = (wz(c)*wy(j))*wm
            r(ix(1), iy(j), kl(c)) = r(ix(1), iy(j), kl(c)) + wx(1)*wjz
            r(ix(2), iy(j), kl(c)) = r(ix(2), iy(j), kl(c)) + wx(2)*wjz
            r(ix(3), iy(j), kl(c)) = r(ix(3), iy(j), kl(c)) + wx(3)*wjz
          end do
        end do
      end do
    end do
  end subroutine deposit_tsc

  !> 1D and 3D TSC interpolation of the acceleration mesh (and the potential) from this
  !> rank's planes, one partial sum per plane, added in plane order (see interpolate).
  subroutine interp_tsc(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nd, ny, nz, c, i, j, ix(3), iy(3), kl(3)
    real(dp) :: fc(blk, 3), wx(3), wy(3), wz(3), w, v(4, 3), u(4)
    logical :: want_pot
    n = pm%n
    nd = pm%ndim
    want_pot = present(pot)
    ny = 1
    iy = 1
    wy = [1.0_dp, 0.0_dp, 0.0_dp]
    if (nd == 3) ny = 3
    associate (a => pm%accm, phi => pm%phi)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells_tsc(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          call tsc_planes(pm, ic(q, nd), fc(q, nd), nz, kl, wz)
          call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
          if (nd == 3) call tsc_axis(n, ic(q, 2), fc(q, 2), iy, wy)
          v = 0.0_dp
          do c = 1, nz
            if (kl(c) == 0) cycle
            do j = 1, ny
              u = 0.0_dp
              do i = 1, 3
                u(1:nd) = u(1:nd) + wx(i)*a(:, ix(i), iy(j), kl(c))
                if (want_pot) u(4) = u(4) + wx(i)*phi(ix(i), iy(j), kl(c))
              end do
              w = wz(c)*wy(j)
              v(:, c) = v(:, c) + w*u
            end do
          end do
          acc(:, p) = (v(1:nd, 1) + v(1:nd, 2)) + v(1:nd, 3)
          if (want_pot) pot(p) = (v(4, 1) + v(4, 2)) + v(4, 3)
        end do
      end do
    end associate
  end subroutine interp_tsc

  !> 2D TSC interpolation of the finite differences of the potential (no acceleration
  !> mesh, as interp_2d): per own plane c of the cloud, v_c = w_c sum_i wx_i D phi(ix_i, c).
  subroutine interp_tsc_2d(pm, x, acc, pot)
    type(pm_t), intent(in) :: pm
    real(dp), intent(in) :: x(:, :)
    real(dp), intent(out) :: acc(:, :)
    real(dp), intent(out), optional :: pot(:)
    integer :: p, p0, q, nb, ic(blk, 3), n, nz, c, i, ix(3), kl(3), kk, ii
    real(dp) :: fc(blk, 3), wx(3), wz(3), c1, c2, v(3, 3), ax, az, ap
    logical :: want_pot
    n = pm%n
    want_pot = present(pot)
    if (pm%order == 4) then
      c1 = -8.0_dp/(12.0_dp*pm%delta)
      c2 = 1.0_dp/(12.0_dp*pm%delta)
    else
      c1 = -1.0_dp/(2.0_dp*pm%delta)
      c2 = 0.0_dp
    end if
    associate (phi => pm%phi, ip1 => pm%ip1, im1 => pm%im1, ip2 => pm%ip2, im2 => pm%im2)
      do p0 = 1, size(x, 2), blk
        nb = min(blk, size(x, 2) - p0 + 1)
        call block_cells_tsc(pm, x, p0, nb, ic, fc)
        do q = 1, nb
          p = p0 + q - 1
          call tsc_planes(pm, ic(q, 2), fc(q, 2), nz, kl, wz)
          call tsc_axis(n, ic(q, 1), fc(q, 1), ix, wx)
          v = 0.0_dp
          do c = 1, nz
            kk = kl(c)
            if (kk == 0) cycle
            ax = 0.0_dp
            az = 0.0_dp
            ap = 0.0_dp
            do i = 1, 3
              ii = ix(i)
              ax = ax + wx(i)*(c1*(phi(ip1(ii), 1, kk) - phi(im1(ii), 1, kk)) &
                               + c2*(phi(ip2(ii), 1, kk) - phi(im2(ii), 1, kk)))
              az = az + wx(i)*(c1*(phi(ii, 1, kk + 1) - phi(ii, 1, kk - 1)) &
                               + c2*(phi(ii, 1, kk + 2) - phi(ii, 1, kk - 2)))
              if (want_pot) ap = ap + wx(i)*phi(ii, 1, kk)
            end do
            v(1, c) = wz(c)*ax
            v(2, c) = wz(c)*az
            v(3, c) = wz(c)*ap
          end do
          acc(1, p) = (v(1, 1) + v(1, 2)) + v(1, 3)
          acc(2, p) = (v(2, 1) + v(2, 2)) + v(2, 3)
          if (want_pot) pot(p) = (v(3, 1) + v(3, 2)) + v(3, 3)
        end do
      end do
    end associate
  end subroutine interp_tsc_2d

  !> Send each particle (x, m) to the owner(s) of the slab planes its cloud touches (CIC: i0,
  !> i0+1; TSC: i0-1, i0, i0+1 with i0 the nearest plane), each owner once, never to itself.
  !> On return (pm%rt_*): particles per rank sent and received, the local particle of each
  !> send slot, and the received particles rt_rbuf(1:ndim, :) (positions), rt_rbuf(ndim+1, :)
  !> (masses) that this rank deposits and interpolates.
  subroutine route_out(pm, x, m)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(in) :: x(:, :), m(:)
    integer, allocatable :: pos(:)
    integer :: p, q, o, k0, k1, km, nv, nd, e, nsend, nrecv, np, me, nq
    real(dp) :: f, t0
    t0 = MPI_Wtime()
    nd = pm%ndim
    nv = nd + 1
    np = size(m)
    me = pm%rank
    if (.not. allocated(pm%rt_scnt)) allocate(pm%rt_scnt(0:pm%nranks - 1), pm%rt_rcnt(0:pm%nranks - 1), &
                                              pm%rt_sdsp(0:pm%nranks - 1), pm%rt_rdsp(0:pm%nranks - 1))
    if (allocated(pm%rt_dest)) then
      if (size(pm%rt_dest, 2) < np) deallocate(pm%rt_dest)
    end if
    if (.not. allocated(pm%rt_dest)) allocate(pm%rt_dest(3, grown(np)))
    nq = 2
    if (pm%tsc) nq = 3
    allocate(pos(0:pm%nranks - 1))
    associate (scnt => pm%rt_scnt, rcnt => pm%rt_rcnt, sdsp => pm%rt_sdsp, rdsp => pm%rt_rdsp, &
               dest => pm%rt_dest)
      scnt = 0
      if (pm%tsc) then
        do p = 1, np
          call cell_of_tsc(pm, x(nd, p), k0, f)
          km = k0 - 1
          if (km < 0) km = pm%n - 1
          k1 = k0 + 1
          if (k1 == pm%n) k1 = 0
          dest(1, p) = pm%owner(km)
          dest(2, p) = pm%owner(k0)
          dest(3, p) = pm%owner(k1)
          if (dest(3, p) == dest(1, p) .or. dest(3, p) == dest(2, p)) dest(3, p) = -1
          if (dest(2, p) == dest(1, p)) dest(2, p) = -1
          do q = 1, 3
            if (dest(q, p) == me) dest(q, p) = -1   ! handled in place by deposit/interpolate
            if (dest(q, p) >= 0) scnt(dest(q, p)) = scnt(dest(q, p)) + 1
          end do
        end do
      else
        do p = 1, np
          call cell_of(pm, x(nd, p), k0, f)
          k1 = k0 + 1
          if (k1 == pm%n) k1 = 0
          dest(1, p) = pm%owner(k0)
          dest(2, p) = pm%owner(k1)
          if (dest(2, p) == dest(1, p)) dest(2, p) = -1
          if (dest(1, p) == me) dest(1, p) = -1      ! handled in place by deposit/interpolate
          if (dest(2, p) == me) dest(2, p) = -1
          if (dest(1, p) >= 0) scnt(dest(1, p)) = scnt(dest(1, p)) + 1
          if (dest(2, p) >= 0) scnt(dest(2, p)) = scnt(dest(2, p)) + 1
        end do
      end if
      sdsp(0) = 0
      do o = 1, pm%nranks - 1
        sdsp(o) = sdsp(o - 1) + scnt(o - 1)
      end do
      nsend = sum(scnt)
      call MPI_Alltoall(scnt, 1, MPI_INTEGER, rcnt, 1, MPI_INTEGER, pm%comm, e)
      rdsp(0) = 0
      do o = 1, pm%nranks - 1
        rdsp(o) = rdsp(o - 1) + rcnt(o - 1)
      end do
      nrecv = sum(rcnt)
      if (allocated(pm%rt_sidx)) then
        if (size(pm%rt_sidx) < nsend) deallocate(pm%rt_sidx)
      end if
      if (.not. allocated(pm%rt_sidx)) allocate(pm%rt_sidx(grown(nsend)))
      call ensure_buffer(pm%rt_sbuf, nv, nsend)
      call ensure_buffer(pm%rt_rbuf, nv, nrecv)
      if (nsend > 0) then
        pos = sdsp
        do p = 1, np
          do q = 1, nq
            o = dest(q, p)
            if (o < 0) cycle
            pos(o) = pos(o) + 1
            pm%rt_sidx(pos(o)) = p
            pm%rt_sbuf(1:nd, pos(o)) = x(:, p)
            pm%rt_sbuf(nv, pos(o)) = m(p)
          end do
        end do
      end if
      call MPI_Alltoallv(pm%rt_sbuf, nv*scnt, nv*sdsp, MPI_DOUBLE_PRECISION, &
                         pm%rt_rbuf, nv*rcnt, nv*rdsp, MPI_DOUBLE_PRECISION, pm%comm, e)
    end associate
    pm%rt_nsend = nsend
    pm%rt_nrecv = nrecv
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine route_out

  !> Return the owners' partial (acc, pot) in rt_vbuf to the holders (into rt_sbuf, free
  !> by now) and add them to this rank's own partial sums (already in acc, pot).  Two
  !> partial sums of one particle (its cloud straddles two slabs) are added to the
  !> holder's zero or to each other: the result is the serial v0 + v1 bit for bit.
  subroutine route_back(pm, acc, pot)
    type(pm_t), intent(inout) :: pm
    real(dp), intent(inout) :: acc(:, :)
    real(dp), intent(inout), optional :: pot(:)
    integer :: q, p, nv, nd, e
    real(dp) :: t0
    t0 = MPI_Wtime()
    nd = pm%ndim
    nv = nd + 1
    call MPI_Alltoallv(pm%rt_vbuf, nv*pm%rt_rcnt, nv*pm%rt_rdsp, MPI_DOUBLE_PRECISION, &
                       pm%rt_sbuf, nv*pm%rt_scnt, nv*pm%rt_sdsp, MPI_DOUBLE_PRECISION, pm%comm, e)
    do q = 1, pm%rt_nsend
      p = pm%rt_sidx(q)
      acc(:, p) = acc(:, p) + pm%rt_sbuf(1:nd, q)
      if (present(pot)) pot(p) = pot(p) + pm%rt_sbuf(nv, q)
    end do
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine route_back

  !> buf(nv, >= n): kept if large enough, else reallocated with a quarter to spare.
  subroutine ensure_buffer(buf, nv, n)
    real(dp), allocatable, intent(inout) :: buf(:, :)
    integer, intent(in) :: nv, n
    if (allocated(buf)) then
      if (size(buf, 1) == nv .and. size(buf, 2) >= n) return
      deallocate(buf)
    end if
    allocate(buf(nv, grown(n)))
  end subroutine ensure_buffer

  integer pure function grown(n)
    integer, intent(in) :: n
    grown = max(1, n + n/4)
  end function grown

  !> Precompute which potential planes go where so that every rank with planes gets the ng
  !> planes below and above its slab (periodically), whoever owns them.
  subroutine build_ghost_plan(pm)
    type(pm_t), intent(inout) :: pm
    integer :: r, s, q, nsend, nrecv, nself, plane, g, slot, o
    integer :: need_g(4), need_slot(4), nneed

    allocate(pm%gs_cnt(0:pm%nranks - 1), pm%gs_dsp(0:pm%nranks - 1), &
             pm%gr_cnt(0:pm%nranks - 1), pm%gr_dsp(0:pm%nranks - 1))
    pm%gs_cnt = 0
    pm%gr_cnt = 0
    if (.not. pm%distributed) then
      pm%gs_dsp = 0
      pm%gr_dsp = 0
      allocate(pm%gs_plane(0), pm%gr_slot(0), pm%gc_src(0), pm%gc_dst(0))
      return
    end if
    plane = pm%nax(1)*pm%nax(2)
    ! count
    nsend = 0
    nrecv = 0
    nself = 0
    do r = 0, pm%nranks - 1
      call needed_planes(pm, r, need_g, need_slot, nneed)
      do q = 1, nneed
        o = pm%owner(need_g(q))
        if (r == pm%rank .and. o == pm%rank) then
          nself = nself + 1
        else if (r == pm%rank) then
          nrecv = nrecv + 1
        else if (o == pm%rank) then
          nsend = nsend + 1
        end if
      end do
    end do
    allocate(pm%gs_plane(nsend), pm%gr_slot(nrecv), pm%gc_src(nself), pm%gc_dst(nself))
    ! send list: for each destination in rank order, its needs in order, those I own
    nsend = 0
    do r = 0, pm%nranks - 1
      if (r == pm%rank) cycle
      call needed_planes(pm, r, need_g, need_slot, nneed)
      do q = 1, nneed
        if (pm%owner(need_g(q)) /= pm%rank) cycle
        nsend = nsend + 1
        pm%gs_plane(nsend) = need_g(q) - pm%start + 1
        pm%gs_cnt(r) = pm%gs_cnt(r) + plane
      end do
    end do
    ! receive list: for each source in rank order, my needs in order, those it owns
    call needed_planes(pm, pm%rank, need_g, need_slot, nneed)
    nrecv = 0
    nself = 0
    do s = 0, pm%nranks - 1
      do q = 1, nneed
        g = need_g(q)
        slot = need_slot(q)
        if (pm%owner(g) /= s) cycle
        if (s == pm%rank) then
          nself = nself + 1
          pm%gc_src(nself) = g - pm%start + 1
          pm%gc_dst(nself) = slot
        else
          nrecv = nrecv + 1
          pm%gr_slot(nrecv) = slot
          pm%gr_cnt(s) = pm%gr_cnt(s) + plane
        end if
      end do
    end do
    pm%gs_dsp(0) = 0
    pm%gr_dsp(0) = 0
    do r = 1, pm%nranks - 1
      pm%gs_dsp(r) = pm%gs_dsp(r - 1) + pm%gs_cnt(r - 1)
      pm%gr_dsp(r) = pm%gr_dsp(r - 1) + pm%gr_cnt(r - 1)
    end do
  end subroutine build_ghost_plan

  !> Ghost planes rank r needs: global plane and its slot in r's phi(:, :, 1-ng:nloc+ng).
  pure subroutine needed_planes(pm, r, need_g, need_slot, nneed)
    type(pm_t), intent(in) :: pm
    integer, intent(in) :: r
    integer, intent(out) :: need_g(4), need_slot(4), nneed
    integer :: o, nl, st
    nneed = 0
    need_g = 0
    need_slot = 0
    nl = pm%nloc_all(r)
    st = pm%start_all(r)
    if (nl == 0) return
    do o = -pm%ng, -1
      nneed = nneed + 1
      need_g(nneed) = modulo(st + o, pm%n)
      need_slot(nneed) = o + 1
    end do
    do o = 1, pm%ng
      nneed = nneed + 1
      need_g(nneed) = modulo(st + nl - 1 + o, pm%n)
      need_slot(nneed) = nl + o
    end do
  end subroutine needed_planes

  !> Fill the ghost planes of phi (local copies and one Alltoallv).
  subroutine exchange_ghosts(pm)
    type(pm_t), intent(inout) :: pm
    real(dp), allocatable :: sbuf(:, :, :), rbuf(:, :, :)
    integer :: q, e
    real(dp) :: t0
    if (.not. pm%distributed) return
    t0 = MPI_Wtime()
    do q = 1, size(pm%gc_src)
      pm%phi(:, :, pm%gc_dst(q)) = pm%phi(:, :, pm%gc_src(q))
    end do
    if (pm%nranks > 1) then
      allocate(sbuf(pm%nax(1), pm%nax(2), size(pm%gs_plane)), &
               rbuf(pm%nax(1), pm%nax(2), size(pm%gr_slot)))
      do q = 1, size(pm%gs_plane)
        sbuf(:, :, q) = pm%phi(:, :, pm%gs_plane(q))
      end do
      call MPI_Alltoallv(sbuf, pm%gs_cnt, pm%gs_dsp, MPI_DOUBLE_PRECISION, &
                         rbuf, pm%gr_cnt, pm%gr_dsp, MPI_DOUBLE_PRECISION, pm%comm, e)
      do q = 1, size(pm%gr_slot)
        pm%phi(:, :, pm%gr_slot(q)) = rbuf(:, :, q)
      end do
    end if
    pm%seconds(PM_PH_COMM) = pm%seconds(PM_PH_COMM) + (MPI_Wtime() - t0)
  end subroutine exchange_ghosts
end module asph_pm

!> The one PM solver the f2py test layer (asph_pm_api) drives.  Kept out of the API module
!> because f2py must not see derived types.
module asph_pm_session
  use asph_pm, only: pm_t
  implicit none
  private
  public :: pm_session

  type(pm_t), save, target :: pm_session
end module asph_pm_session
