!> The PM solver's state (asph_pm): the mesh and its FFTW plans, the slab layout, the
!> routing and ghost-plane buffers, the phase timers.  (The scene's `&pm` group is
!> asph_pm_options, which the configuration reads without the solver.)
module asph_pm_mesh
  use, intrinsic :: iso_c_binding
  use mpi_f08, only: MPI_Comm
  use asph_kinds, only: dp, i8
  implicit none
  private
  public :: pm_t, gradient_coefficients


  !> Timed phases (seconds per rank, accumulated until pm_timers_reset).
  integer, parameter, public :: pm_n_phases = 5
  integer, parameter, public :: PM_PH_ASSIGN = 1, PM_PH_FFT = 2, PM_PH_GREEN = 3, &
                                PM_PH_INTERP = 4, PM_PH_COMM = 5
  character(len=10), parameter, public :: pm_phase_names(pm_n_phases) = [character(len=10) :: &
    'assign', 'fft', 'green_grad', 'interp', 'comm']
  !> Which mesh pm_gather_mesh returns.
  integer, parameter, public :: PM_MESH_DENSITY = 1, PM_MESH_POTENTIAL = 2

  real(dp), parameter, public :: four_pi_g = 1.5_dp   !< code units, PHYSICS.md §1.6
  integer, parameter, public :: blk = 256              !< particles per block of the CIC loops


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


  !> The finite-difference gradient g = c1 (P+1 - P-1) + c2 (P+2 - P-2) of the mesh
  !> potential: 4-point (c1 = -8/(12 Delta), c2 = 1/(12 Delta)) or 2-point (c2 = 0).
  pure subroutine gradient_coefficients(pm, c1, c2)
    type(pm_t), intent(in) :: pm
    real(dp), intent(out) :: c1, c2
    if (pm%order == 4) then
      c1 = -8.0_dp/(12.0_dp*pm%delta)
      c2 = 1.0_dp/(12.0_dp*pm%delta)
    else
      c1 = -1.0_dp/(2.0_dp*pm%delta)
      c2 = 0.0_dp
    end if
  end subroutine gradient_coefficients
end module asph_pm_mesh
