!> Hierarchical power-of-two time bins (`&time timestep = 'bins'`, docs/timebins.md).
!>
!> The run is cut into blocks (to the next output, or dt_max if shorter) whose length dw
!> (in t, or in tau with expansion) is an integer timeline of 2^max_bins ticks.  A particle
!> on bin k takes steps of dt_k = dw / 2^k = 2^(max_bins - k) ticks, each starting on a
!> multiple of its own length, so the bins nest (Springel 2005 §3, SWIFT): at a tick every
!> particle whose step ends there is active, and all are synchronised at the block's end.
!> This module holds the timeline arithmetic and the neighbour pass of the limiter; the
!> integrator (asph_integrator) does the kicks, drifts and forces.
module asph_timebins
  use asph_kinds, only: dp, i8, max_dim
  use asph_box, only: box_t
  use asph_neighbours, only: pairs_t
  implicit none
  private
  public :: timeline_t, timeline_open, bin_ticks, w_at, bin_for_step, sync_bin, max_neighbour_bin, &
            bin_histogram

  type :: timeline_t
    logical :: open = .false.         !< a block is in progress
    real(dp) :: w0 = 0.0_dp           !< the block's start (t, or tau)
    real(dp) :: dw = 0.0_dp           !< the block's length
    integer :: max_bins = 0
    integer(i8) :: nticks = 0         !< 2^max_bins
    integer(i8) :: ti = 0             !< the present tick
    ! counters over the run (what `asph bench` prints)
    integer(i8) :: syncs = 0          !< steps of the smallest active bin taken
    integer(i8) :: gas_updates = 0    !< gas particles kicked (active) over those steps
    integer(i8) :: dm_updates = 0     !< dark-matter particles kicked over those steps
    integer(i8) :: wakes = 0          !< inactive gas particles woken by the limiter
  end type timeline_t

contains

  !> A new block of length dw from w0, every particle synchronised at its start.
  subroutine timeline_open(tl, w0, dw, max_bins)
    type(timeline_t), intent(inout) :: tl
    real(dp), intent(in) :: w0, dw
    integer, intent(in) :: max_bins
    tl%open = .true.
    tl%w0 = w0
    tl%dw = dw
    tl%max_bins = max_bins
    tl%nticks = 2_i8**max_bins
    tl%ti = 0
  end subroutine timeline_open

  !> The length of a step on bin k, in ticks.
  integer(i8) pure function bin_ticks(tl, k)
    type(timeline_t), intent(in) :: tl
    integer, intent(in) :: k
    bin_ticks = 2_i8**(tl%max_bins - k)
  end function bin_ticks

  !> The time (t or tau) at tick ti (a real tick: a step's midpoint may be half-integral);
  !> the block's end exactly at ti = nticks.
  real(dp) pure function w_at(tl, ti)
    type(timeline_t), intent(in) :: tl
    real(dp), intent(in) :: ti
    if (ti >= real(tl%nticks, dp)) then
      w_at = tl%w0 + tl%dw
    else
      w_at = tl%w0 + tl%dw*(ti/real(tl%nticks, dp))
    end if
  end function w_at

  !> The coarsest bin whose step dw/2^k does not exceed dt (k >= 0); > max_bins when even
  !> the deepest bin is too long (the caller reports it).
  integer pure function bin_for_step(tl, dt) result(k)
    type(timeline_t), intent(in) :: tl
    real(dp), intent(in) :: dt
    real(dp) :: len
    k = 0
    len = tl%dw
    do while (len > dt .and. k <= tl%max_bins)
      k = k + 1
      len = 0.5_dp*len
    end do
  end function bin_for_step

  !> The coarsest bin a step starting at tick ti may take: ti must be a multiple of the
  !> step, so a particle moves to a larger step only where that step's grid meets it.
  integer pure function sync_bin(tl, ti) result(k)
    type(timeline_t), intent(in) :: tl
    integer(i8), intent(in) :: ti
    if (ti == 0) then
      k = 0
    else
      k = max(0, tl%max_bins - trailz(ti))
    end if
  end function sync_bin

  !> For every particle in a pair with an `involved` one, the finest (largest) bin among its
  !> `counted` kernel neighbours (-1 when none): pairs of the list closer than the larger
  !> of the two reaches (the kernels' support, 3 h or 3 h_max for ASPH).  Only the pairs
  !> with an involved particle are visited (the active ones: the cost follows them);
  !> `subset`, when given, lists them (asph_neighbours' active_pairs).
  subroutine max_neighbour_bin(box, x, reach, pairs, tbin, involved, counted, kmax, subset)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: x(:, :), reach(:)
    type(pairs_t), intent(in) :: pairs
    integer, intent(in) :: tbin(:)
    logical, intent(in) :: involved(:), counted(:)
    integer, intent(out) :: kmax(:)
    integer, intent(in), optional :: subset(:)
    integer :: k, kk, nloop, i, j, d
    real(dp) :: dx(max_dim), r
    kmax = -1
    dx = 0.0_dp
    nloop = pairs%n
    if (present(subset)) nloop = size(subset)
    do kk = 1, nloop
      k = kk
      if (present(subset)) k = subset(kk)
      i = pairs%i(k)
      j = pairs%j(k)
      if (.not. (involved(i) .or. involved(j))) cycle
      if (.not. (counted(i) .or. counted(j))) cycle
      do d = 1, box%ndim             ! the minimum image, inline (the hot loop): both in
        dx(d) = x(d, i) - x(d, j)    ! [0, L), one shift suffices (as min_image but at |dx| = L/2)
        if (box%periodic) then
          if (dx(d) > 0.5_dp*box%size(d)) then
            dx(d) = dx(d) - box%size(d)
          else if (dx(d) < -0.5_dp*box%size(d)) then
            dx(d) = dx(d) + box%size(d)
          end if
        end if
      end do
      r = max(reach(i), reach(j))
      if (sum(dx(1:box%ndim)**2) >= r*r) cycle
      if (counted(j)) kmax(i) = max(kmax(i), tbin(j))
      if (counted(i)) kmax(j) = max(kmax(j), tbin(i))
    end do
  end subroutine max_neighbour_bin

  !> Particles per bin 0..max_bins of the given bins.
  pure function bin_histogram(max_bins, tbin) result(hist)
    integer, intent(in) :: max_bins
    integer, intent(in) :: tbin(:)
    integer :: hist(0:max_bins)
    integer :: i
    hist = 0
    do i = 1, size(tbin)
      hist(min(max(tbin(i), 0), max_bins)) = hist(min(max(tbin(i), 0), max_bins)) + 1
    end do
  end function bin_histogram
end module asph_timebins
