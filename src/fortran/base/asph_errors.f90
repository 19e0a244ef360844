!> Error codes and the last error message.
!>
!> No routine reachable from Python may `stop`: a failing routine records a message here
!> with `raise_error` and returns a non-zero `ierr`; the API hands both to Python.
module asph_errors
  use asph_kinds, only: dp, i8, msg_len, name_len
  implicit none
  private
  public :: ERR_OK, ERR_INPUT, ERR_STATE, ERR_UNAVAILABLE, ERR_INTERNAL, ERR_IO
  public :: raise_error, last_error_message, last_error_code, clear_error
  public :: error_facts_t, set_error_facts, last_error_facts

  !> The facts of a state error (exit code 3) besides its message, for a caller that wants
  !> them as values (Python's FortranError): the step, the particle (its id; -1: none), the
  !> last step dt, the criterion that limited that step, and the failing quantity.
  type :: error_facts_t
    integer(i8) :: step = -1
    integer(i8) :: particle = -1
    real(dp) :: dt = 0.0_dp
    character(len=name_len) :: criterion = ''
    character(len=name_len) :: quantity = ''
  end type error_facts_t

  integer, parameter :: ERR_OK = 0
  integer, parameter :: ERR_INPUT = 2        !< bad scene or initial conditions (exit code 2)
  integer, parameter :: ERR_STATE = 3        !< the evolving state became invalid (NaN, u < 0, ...)
  integer, parameter :: ERR_UNAVAILABLE = 4  !< a physics option that is not implemented yet
  integer, parameter :: ERR_INTERNAL = 5     !< a bug: an invariant of the code was violated
  integer, parameter :: ERR_IO = 6           !< a file could not be read or written

  ! The error record is owned by this module alone: written by raise_error, read through
  ! the accessors below.
  character(len=msg_len) :: message = ''
  integer :: code = ERR_OK
  type(error_facts_t) :: facts

contains

  !> Record an error; `ierr` receives the code so callers can `return` at once.
  subroutine raise_error(err_code, text, ierr)
    integer, intent(in) :: err_code
    character(len=*), intent(in) :: text
    integer, intent(out) :: ierr
    code = err_code
    message = text
    ierr = err_code
    facts = error_facts_t()
  end subroutine raise_error

  !> Attach facts to the error just raised.
  subroutine set_error_facts(f)
    type(error_facts_t), intent(in) :: f
    facts = f
  end subroutine set_error_facts

  function last_error_facts() result(f)
    type(error_facts_t) :: f
    f = facts
  end function last_error_facts

  function last_error_message() result(text)
    character(len=msg_len) :: text
    text = message
  end function last_error_message

  integer function last_error_code()
    last_error_code = code
  end function last_error_code

  subroutine clear_error()
    code = ERR_OK
    message = ''
    facts = error_facts_t()
  end subroutine clear_error
end module asph_errors
