!> Namelist text -> flat `group.key` entries, for the /Scene attributes of a snapshot.
!>
!> The same rule as asph.snapshot.scene_attributes (which uses f90nml), so both writers
!> store the same attributes for the same text:
!>   * group and key names in lower case, joined by a dot (`physics.hydro`);
!>   * a quoted value is a string (doubled quotes undone, trailing blanks dropped);
!>     T, F, .true., .false. (any case, with or without dots) are logicals; a bare number
!>     without '.', exponent, NaN or Infinity is an integer, otherwise a real;
!>   * `r*value` repeats the value r times; one value makes a scalar, several an array
!>     (integers and reals mixed: all reals).
!> Comments (`!`) and text outside groups are skipped.  Indexed keys (`x(2) = `), derived
!> types (`a%b = `) and null values (`1, , 2`) are not supported: the text given here is the
!> engine's own resolved scene (gfortran's namelist output), which has none of them.
module asph_nml_flatten
  use asph_kinds, only: dp, i8
  use asph_text, only: lower_case
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: nml_value_t, nml_entry_t, flatten_namelist, nml_is_true, KIND_STR, KIND_INT, KIND_REAL, KIND_BOOL

  integer, parameter :: KIND_STR = 1, KIND_INT = 2, KIND_REAL = 3, KIND_BOOL = 4

  type :: nml_value_t
    character(len=:), allocatable :: text   !< a string's content, or the token of a number/logical
    integer :: kind = 0
  end type nml_value_t

  type :: nml_entry_t
    character(len=:), allocatable :: key    !< 'group.key'
    integer :: kind = 0                     !< the kind of all values (KIND_*)
    integer :: n = 0                        !< number of values
    type(nml_value_t), allocatable :: values(:)
  end type nml_entry_t

  character(len=*), parameter :: blanks = ' '//achar(9)//achar(10)//achar(13)

contains

  subroutine flatten_namelist(text, entries, n_entries, ierr)
    character(len=*), intent(in) :: text
    type(nml_entry_t), allocatable, intent(out) :: entries(:)
    integer, intent(out) :: n_entries
    integer, intent(out) :: ierr
    integer :: p, q, n, repeat, k
    character(len=:), allocatable :: group, word
    logical :: is_key, quoted

    ierr = 0
    n_entries = 0
    allocate(entries(16))
    n = len(text)
    p = 1
    groups: do
      call skip_space(text, p, .false.)
      if (p > n) exit groups
      if (text(p:p) /= '&' .and. text(p:p) /= '$') then
        call skip_line(text, p)
        cycle groups
      end if
      p = p + 1
      q = p
      do while (q <= n)
        if (scan(text(q:q), blanks//',/!') /= 0) exit
        q = q + 1
      end do
      group = lower_case(text(p:q - 1))
      p = q
      if (group == 'end' .or. len(group) == 0) cycle groups
      body: do
        call skip_space(text, p, .true.)
        if (p > n) then
          call raise_error(ERR_INPUT, 'scene text: group &'//group//' is not closed with /', ierr)
          return
        end if
        if (text(p:p) == '/') then
          p = p + 1
          exit body
        end if
        if (text(p:p) == '&' .or. text(p:p) == '$') then     ! &end closes the group
          p = p + 1
          do while (p <= n)
            if (scan(text(p:p), blanks//',/!') /= 0) exit
            p = p + 1
          end do
          exit body
        end if
        call next_token(text, p, word, quoted, is_key, repeat, ierr)
        if (ierr /= 0) return
        if (is_key) then
          if (verify(lower_case(word), 'abcdefghijklmnopqrstuvwxyz0123456789_') /= 0) then
            call raise_error(ERR_INPUT, 'scene text: &'//group//' '//word// &
                             ': indexed or derived-type keys are not supported here', ierr)
            return
          end if
          if (n_entries == size(entries)) call grow(entries)
          n_entries = n_entries + 1
          entries(n_entries)%key = group//'.'//lower_case(word)
          entries(n_entries)%n = 0
          entries(n_entries)%kind = 0
          allocate(entries(n_entries)%values(4))
          cycle body
        end if
        if (n_entries == 0) then
          call raise_error(ERR_INPUT, 'scene text: a value before any key in &'//group, ierr)
          return
        end if
        do k = 1, repeat
          call add_value(entries(n_entries), word, quoted, ierr)
          if (ierr /= 0) return
        end do
      end do body
    end do groups
    do k = 1, n_entries
      if (entries(k)%n == 0) then
        call raise_error(ERR_INPUT, 'scene text: key '//entries(k)%key//' has no value', ierr)
        return
      end if
    end do
  end subroutine flatten_namelist

  !> Skip blanks (and, inside a group, commas) and `!` comments.
  subroutine skip_space(text, p, commas)
    character(len=*), intent(in) :: text
    integer, intent(inout) :: p
    logical, intent(in) :: commas
    do while (p <= len(text))
      if (scan(text(p:p), blanks) /= 0 .or. (commas .and. text(p:p) == ',')) then
        p = p + 1
      else if (text(p:p) == '!') then
        call skip_line(text, p)
      else
        exit
      end if
    end do
  end subroutine skip_space

  subroutine skip_line(text, p)
    character(len=*), intent(in) :: text
    integer, intent(inout) :: p
    integer :: k
    k = index(text(p:), achar(10))
    if (k == 0) then
      p = len(text) + 1
    else
      p = p + k
    end if
  end subroutine skip_line

  !> The next key (a word followed by '='), or value (quoted string or bare word) with
  !> its repeat count.
  subroutine next_token(text, p, word, quoted, is_key, repeat, ierr)
    character(len=*), intent(in) :: text
    integer, intent(inout) :: p
    character(len=:), allocatable, intent(out) :: word
    logical, intent(out) :: quoted, is_key
    integer, intent(out) :: repeat
    integer, intent(out) :: ierr
    integer :: q, n, ios, star
    ierr = 0
    n = len(text)
    quoted = .false.
    is_key = .false.
    repeat = 1
    if (text(p:p) == '"' .or. text(p:p) == "'") then
      call quoted_string(text, p, word, ierr)
      quoted = .true.
      return
    end if
    q = p
    do while (q <= n)
      if (scan(text(q:q), blanks//',/!="'//"'") /= 0) exit
      q = q + 1
    end do
    word = text(p:q - 1)
    p = q
    ! a key: the word is followed (after blanks) by '='
    q = p
    do while (q <= n)
      if (scan(text(q:q), blanks) == 0) exit
      q = q + 1
    end do
    if (q <= n) then
      if (text(q:q) == '=') then
        is_key = .true.
        p = q + 1
        return
      end if
    end if
    if (len(word) == 0) then
      call raise_error(ERR_INPUT, 'scene text: unexpected character '''//text(p:p)//'''', ierr)
      return
    end if
    star = index(word, '*')
    if (star > 1) then
      if (verify(word(1:star - 1), '0123456789') == 0) then
        read(word(1:star - 1), *, iostat=ios) repeat
        if (ios /= 0 .or. repeat < 1) then
          call raise_error(ERR_INPUT, 'scene text: bad repeat count in '''//word//'''', ierr)
          return
        end if
        if (star == len(word)) then          ! r*'string'
          if (p <= n) then
            if (text(p:p) == '"' .or. text(p:p) == "'") then
              call quoted_string(text, p, word, ierr)
              quoted = .true.
              return
            end if
          end if
          call raise_error(ERR_INPUT, 'scene text: null values (r*) are not supported', ierr)
          return
        end if
        word = word(star + 1:)
      end if
    end if
  end subroutine next_token

  subroutine quoted_string(text, p, word, ierr)
    character(len=*), intent(in) :: text
    integer, intent(inout) :: p
    character(len=:), allocatable, intent(out) :: word
    integer, intent(out) :: ierr
    character(len=1) :: delim
    integer :: n
    ierr = 0
    n = len(text)
    delim = text(p:p)
    p = p + 1
    word = ''
    do
      if (p > n) then
        call raise_error(ERR_INPUT, 'scene text: unterminated string', ierr)
        return
      end if
      if (text(p:p) == delim) then
        if (p < n) then
          if (text(p + 1:p + 1) == delim) then   ! a doubled delimiter stands for itself
            word = word//delim
            p = p + 2
            cycle
          end if
        end if
        p = p + 1
        exit
      end if
      word = word//text(p:p)
      p = p + 1
    end do
    word = trim(word)
  end subroutine quoted_string

  !> Classify a value and append it; integers and reals in one key make all reals.
  subroutine add_value(entry, word, quoted, ierr)
    type(nml_entry_t), intent(inout) :: entry
    character(len=*), intent(in) :: word
    logical, intent(in) :: quoted
    integer, intent(out) :: ierr
    type(nml_value_t), allocatable :: bigger(:)
    integer :: kind
    ierr = 0
    if (quoted) then
      kind = KIND_STR
    else
      kind = classify(word)
      if (kind == 0) then
        call raise_error(ERR_INPUT, 'scene text: '//entry%key//' = '//word//': not a number, logical or '// &
                         'quoted string', ierr)
        return
      end if
    end if
    if (entry%n == 0) then
      entry%kind = kind
    else if (entry%kind /= kind) then
      if ((entry%kind == KIND_INT .and. kind == KIND_REAL) .or. (entry%kind == KIND_REAL .and. kind == KIND_INT)) then
        entry%kind = KIND_REAL
      else
        call raise_error(ERR_INPUT, 'scene text: '//entry%key//' mixes values of different types', ierr)
        return
      end if
    end if
    if (entry%n == size(entry%values)) then
      allocate(bigger(2*size(entry%values)))
      bigger(1:entry%n) = entry%values(1:entry%n)
      call move_alloc(bigger, entry%values)
    end if
    entry%n = entry%n + 1
    entry%values(entry%n)%text = word
    entry%values(entry%n)%kind = kind
  end subroutine add_value

  integer function classify(word) result(kind)
    character(len=*), intent(in) :: word
    character(len=len(word)) :: w
    integer :: ios, start
    integer(i8) :: i
    real(dp) :: x
    kind = 0
    w = lower_case(word)
    start = 1
    if (len(w) == 0) return
    if (w(1:1) == '+' .or. w(1:1) == '-') start = 2
    if (start > len(w)) return
    if (len_trim(w) >= start) then
      if (verify(trim(w(start:)), '0123456789') == 0) then
        read(w, *, iostat=ios) i
        if (ios == 0) kind = KIND_INT
        return
      end if
    end if
    if (trim(w(start:)) == 'nan' .or. trim(w(start:)) == 'inf' .or. trim(w(start:)) == 'infinity') then
      kind = KIND_REAL
      return
    end if
    if (scan(w(start:start), '0123456789.') /= 0 .and. verify(trim(w), '+-0123456789.ed') == 0) then
      read(w, *, iostat=ios) x
      if (ios == 0) then
        kind = KIND_REAL
        return
      end if
    end if
    if (w == 't' .or. w == 'f' .or. w == '.t.' .or. w == '.f.' .or. w == '.true.' .or. w == '.false.' &
        .or. w == 'true' .or. w == 'false' .or. w == '.t' .or. w == '.f') kind = KIND_BOOL
  end function classify

  !> The value of a token that classify() called a logical.
  logical function nml_is_true(word)
    character(len=*), intent(in) :: word
    integer :: k
    k = verify(word, ' .')
    nml_is_true = .false.
    if (k > 0) nml_is_true = word(k:k) == 't' .or. word(k:k) == 'T'
  end function nml_is_true

  subroutine grow(entries)
    type(nml_entry_t), allocatable, intent(inout) :: entries(:)
    type(nml_entry_t), allocatable :: bigger(:)
    integer :: k
    allocate(bigger(2*size(entries)))
    do k = 1, size(entries)
      call move_entry(entries(k), bigger(k))
    end do
    call move_alloc(bigger, entries)
  end subroutine grow

  subroutine move_entry(a, b)
    type(nml_entry_t), intent(inout) :: a
    type(nml_entry_t), intent(inout) :: b
    if (allocated(a%key)) call move_alloc(a%key, b%key)
    if (allocated(a%values)) call move_alloc(a%values, b%values)
    b%kind = a%kind
    b%n = a%n
  end subroutine move_entry
end module asph_nml_flatten
