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
!> The solver is four modules: asph_pm_mesh (the state pm_t), asph_pm_clouds
!> (CIC/TSC assignment and interpolation), asph_pm_slabs (routing and ghost planes) and this
!> one (creating the mesh and plans, the Poisson solve, the gradient, the entry points).
!>
!> Every entry point is collective over the communicator given to pm_create.
module asph_pm
  use, intrinsic :: iso_c_binding
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use mpi_f08
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INPUT, ERR_STATE, ERR_INTERNAL, raise_error
  use asph_domain, only: domain_t
  use asph_pm_mesh
  use asph_pm_clouds, only: deposit, interpolate
  use asph_pm_slabs, only: sum_density, route_out, route_back, build_ghost_plan, exchange_ghosts, ensure_buffer
  implicit none
  private
  include 'fftw3-mpi.f03'

  public :: pm_t, pm_create, pm_destroy, pm_accelerations, pm_density, pm_gather_mesh, &
            pm_timers_reset, pm_mesh_size, pm_time_transforms
  public :: pm_n_phases, PM_PH_ASSIGN, PM_PH_FFT, PM_PH_GREEN, PM_PH_INTERP, PM_PH_COMM, pm_phase_names, &
            PM_MESH_DENSITY, PM_MESH_POTENTIAL

  logical, save :: fftw_mpi_ready = .false.

contains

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

  !> Non-finite positions or masses, or positions beyond `far`.  The common case (all good)
  !> is one counting pass that vectorises (.not. (|x| <= far) is true for NaN and Inf too);
  !> only when it finds something is the reason looked for.
  subroutine scan_particles(x, m, far, local_err, why)
    real(dp), intent(in) :: x(:, :), m(:), far
    integer, intent(inout) :: local_err
    character(len=*), intent(inout) :: why
    integer :: p, d, nbad
    logical :: bad_x, bad_m, bad_far
    nbad = 0
    do p = 1, size(m)
      do d = 1, size(x, 1)
        nbad = nbad + merge(1, 0, .not. (abs(x(d, p)) <= far))
      end do
      nbad = nbad + merge(1, 0, .not. (abs(m(p)) <= huge(1.0_dp)))
    end do
    if (nbad == 0) return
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
    call gradient_coefficients(pm, c1, c2)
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

end module asph_pm
