!> Exact self-gravity of plane-parallel sheets in a periodic 1D box (PHYSICS.md §6.2):
!>
!>   g~_i = -4 pi G sum_{j /= i} m_j S(x_i - x_j),   S(d) = 1/2 - (d mod L)/L,
!>
!> the mean-subtracted periodic Green's function (a jump 4 pi G m across each sheet, a
!> slope -4 pi G m / L, zero mean).  With the positions sorted this is O(N log N):
!> sum_j m_j S(x_i - x_j) = (M - m_i)/2 - (x_i (M - m_i) - (X - m_i x_i))/L - M_above(i),
!> M and X the total mass and mass moment, M_above the mass strictly above x_i plus half of
!> the mass at x_i itself (coincident sheets exert no force on each other).
!> 4 pi G = 3/2 in code units (§1.6).
module asph_sheets
  use asph_kinds, only: dp, i8
  use asph_sort, only: sort_by_keys, real_sort_key
  implicit none
  private
  public :: sheet_accelerations

  real(dp), parameter :: four_pi_g = 1.5_dp

contains

  subroutine sheet_accelerations(x, m, box, acc)
    real(dp), intent(in) :: x(:), m(:), box
    real(dp), intent(out) :: acc(:)
    integer :: n, k, i, k_end
    integer, allocatable :: order(:)
    real(dp) :: total_m, total_x, above, tied
    n = size(x)
    allocate(order(n))
    call sort_index(x, order)
    total_m = sum(m)
    total_x = sum(m*x)
    above = total_m
    k = 1
    do while (k <= n)          ! one group of coincident positions at a time
      k_end = k
      do while (k_end < n)
        if (x(order(k_end + 1)) /= x(order(k))) exit
        k_end = k_end + 1
      end do
      tied = sum(m(order(k:k_end)))
      above = above - tied
      do i = k, k_end
        associate (j => order(i))
          acc(j) = -four_pi_g*(0.5_dp*(total_m - m(j)) - (x(j)*(total_m - m(j)) - (total_x - m(j)*x(j)))/box &
                               - above - 0.5_dp*(tied - m(j)))
        end associate
      end do
      k = k_end + 1
    end do
  end subroutine sheet_accelerations

  !> Indices that sort x ascending (stable: equal positions keep their index order).
  subroutine sort_index(x, order)
    real(dp), intent(in) :: x(:)
    integer, intent(out) :: order(:)
    integer(i8), allocatable :: place(:)
    integer :: i
    order = [(i, i = 1, size(x))]
    place = [(int(i, i8), i = 1, size(x))]
    call sort_by_keys(real_sort_key(x), place, order)
  end subroutine sort_index
end module asph_sheets
