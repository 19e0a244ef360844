!> Sorting particles: a stable merge sort of indices by two integer keys, and the map of a
!> double to an integer key with the same order (so positions sort through the same code).
module asph_sort
  use asph_kinds, only: dp, i8
  implicit none
  private
  public :: sort_by_keys, real_sort_key

contains

  !> Reorder `order` (indices into key and seq) by (key, seq) ascending: a stable bottom-up
  !> merge sort, so equal keys keep their seq order.
  subroutine sort_by_keys(key, seq, order)
    integer(i8), intent(in) :: key(:), seq(:)
    integer, intent(inout) :: order(:)
    integer, allocatable :: tmp(:)
    integer :: n, width, lo, mid, hi, i, j, k
    logical :: take_left
    n = size(order)
    allocate(tmp(n))
    width = 1
    do while (width < n)
      lo = 1
      do while (lo <= n)
        mid = min(lo + width, n + 1)
        hi = min(lo + 2*width, n + 1)
        i = lo
        j = mid
        k = lo
        do while (k < hi)
          ! take from the left run unless it is spent or the right's head comes first (two
          ! tests: Fortran's .and./.or. need not short-circuit, and order(hi) may not exist)
          take_left = i < mid
          if (take_left .and. j < hi) take_left = .not. before(order(j), order(i))
          if (take_left) then
            tmp(k) = order(i)
            i = i + 1
          else
            tmp(k) = order(j)
            j = j + 1
          end if
          k = k + 1
        end do
        lo = hi
      end do
      order = tmp
      width = 2*width
    end do
  contains
    logical function before(a, b)
      integer, intent(in) :: a, b
      before = key(a) < key(b) .or. (key(a) == key(b) .and. seq(a) < seq(b))
    end function before
  end subroutine sort_by_keys

  !> An integer with the order of x: the IEEE bits of a non-negative double already sort as
  !> integers; for a negative one the magnitude bits are flipped, which reverses their order.
  elemental integer(i8) function real_sort_key(x) result(key)
    real(dp), intent(in) :: x
    key = transfer(x, 1_i8)
    if (key < 0) key = ieor(key, huge(key))
  end function real_sort_key
end module asph_sort
