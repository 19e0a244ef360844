!> The run's warnings: non-fatal anomalies (a run far slower than its start predicted, a
!> step budget it will not meet, ...), counted per kind, rate-limited, and kept for the
!> log and the snapshot (/Code WarningCount, Warnings).
!>
!> A warning is raised with the same facts on every rank (the checks that raise them use
!> quantities the ranks agree on), so every rank holds the same record and rank 0's driver
!> prints it.  The record is owned by this module alone (like asph_errors' error record):
!> `warn` writes it, the drivers drain the lines to print (`next_warning_line`) and read
!> the summary (`warning_summary`, `warning_total`); `reset_warnings` starts a new run.
module asph_warnings
  use asph_kinds, only: i8, msg_len, name_len
  implicit none
  private
  public :: warn, reset_warnings, next_warning_line, warning_total, warning_kinds, warning_summary

  !> Kinds of warning held (a new kind beyond this is counted in the total only).
  integer, parameter :: max_kinds = 16
  !> Lines waiting for a driver to print them; beyond this they are dropped (and counted).
  integer, parameter :: max_pending = 32

  type :: kind_record_t
    character(len=name_len) :: kind = ''
    integer(i8) :: count = 0
    integer(i8) :: first_step = -1
    integer(i8) :: last_step = -1
    character(len=msg_len) :: first = ''     !< the first occurrence's message
  end type kind_record_t

  type(kind_record_t) :: kinds(max_kinds)
  integer :: n_kinds = 0
  integer(i8) :: total = 0
  character(len=msg_len) :: pending(max_pending)
  integer :: n_pending = 0, n_dropped = 0

contains

  !> Record one occurrence of a warning of `kind` at `step`.  The line is queued for
  !> printing on the 1st, 2nd, 3rd, 10th, 100th, ... occurrence of its kind (a condition
  !> that holds on every step is seen, not repeated a million times).
  subroutine warn(kind, step, text)
    character(len=*), intent(in) :: kind, text
    integer(i8), intent(in) :: step
    integer :: k
    integer(i8) :: c
    character(len=32) :: count_text
    total = total + 1
    do k = 1, n_kinds
      if (kinds(k)%kind == kind) exit
    end do
    if (k > n_kinds) then
      if (n_kinds == max_kinds) return
      n_kinds = n_kinds + 1
      kinds(k) = kind_record_t(kind=kind, first_step=step, first=text)
    end if
    kinds(k)%count = kinds(k)%count + 1
    kinds(k)%last_step = step
    c = kinds(k)%count
    if (c <= 3 .or. is_power_of_ten(c)) then
      if (n_pending < max_pending) then
        n_pending = n_pending + 1
        if (c <= 1) then
          pending(n_pending) = trim(text)
        else
          write(count_text, '(a,i0,a)') '(', c, ' times) '
          pending(n_pending) = trim(count_text)//' '//trim(text)      ! truncated at msg_len
        end if
      else
        n_dropped = n_dropped + 1
      end if
    end if
  end subroutine warn

  logical function is_power_of_ten(c)
    integer(i8), intent(in) :: c
    integer(i8) :: p
    p = 10
    do while (p < c)
      p = p*10
    end do
    is_power_of_ten = p == c
  end function is_power_of_ten

  !> The oldest line waiting to be printed (`got` false: none).
  subroutine next_warning_line(text, got)
    character(len=msg_len), intent(out) :: text
    logical, intent(out) :: got
    got = n_pending > 0
    text = ''
    if (n_dropped > 0 .and. n_pending == 0) then
      write(text, '(i0,a)') n_dropped, ' warning lines were not printed (see the snapshot''s /Code Warnings)'
      n_dropped = 0
      got = .true.
      return
    end if
    if (.not. got) return
    text = pending(1)
    pending(1:n_pending - 1) = pending(2:n_pending)
    n_pending = n_pending - 1
  end subroutine next_warning_line

  integer(i8) function warning_total()
    warning_total = total
  end function warning_total

  integer function warning_kinds()
    warning_kinds = n_kinds
  end function warning_kinds

  !> One line per kind: 'kind: N times (steps a-b); first: <message>'.
  function warning_summary(k) result(text)
    integer, intent(in) :: k
    character(len=msg_len) :: text
    character(len=96) :: head
    write(head, '(a,i0,a,i0,a,i0,a)') trim(kinds(k)%kind)//': ', kinds(k)%count, ' times (steps ', &
      kinds(k)%first_step, '-', kinds(k)%last_step, '); first:'
    text = trim(head)//' '//trim(kinds(k)%first)      ! truncated at msg_len
  end function warning_summary

  subroutine reset_warnings()
    kinds = kind_record_t()
    n_kinds = 0
    total = 0
    n_pending = 0
    n_dropped = 0
  end subroutine reset_warnings
end module asph_warnings
