!> Small helpers over the HDF5 Fortran API (1.10), in the types the h5py writer produces:
!> float64, int32, int64, uint32, uint64, h5py's enum bool (int8, FALSE = 0, TRUE = 1) and
!> fixed-length null-padded ASCII strings.  Scalars get a scalar dataspace, arrays a
!> one-dimensional one; datasets are contiguous and uncompressed.
!>
!> Every routine takes `err` intent(inout) and does nothing when it is already non-zero
!> ("sticky" errors), so a writer is a straight sequence of calls checked once at the end;
!> the first object that failed is kept in `h5_failed` for the error message.
module asph_h5
  use, intrinsic :: iso_c_binding, only: c_ptr, c_loc, c_char, c_null_char
  use, intrinsic :: iso_fortran_env, only: int8, int32, int64, real64
  use hdf5
  implicit none
  private
  public :: h5_failed, h5_init, h5_group, h5_open_group, h5_close_group, h5_exists, h5_link
  public :: attr_real, attr_reals, attr_int32, attr_int32s, attr_uint32s, attr_int64, attr_int64s, &
            attr_bool, attr_bools, attr_string, attr_strings
  public :: dset_reals, dset_reals2, dset_reals3, dset_ids, dset_int32s, dset_close, read_dset_reals3
  public :: read_attr_reals, read_attr_int64s, read_dset_shape, read_dset_reals, read_dset_reals2, read_dset_int64s

  character(len=256), save :: h5_failed = ''  !< the object of the first failed call

contains

  !> Open the library (idempotent) and silence its own error printing: we report errors.
  subroutine h5_init(err)
    integer, intent(inout) :: err
    integer :: e
    if (err /= 0) return
    call h5open_f(e)
    if (e == 0) call h5eset_auto_f(0, e)
    call fail_if(e, 'the HDF5 library', err)
  end subroutine h5_init

  subroutine fail_if(e, what, err)
    integer, intent(in) :: e
    character(len=*), intent(in) :: what
    integer, intent(inout) :: err
    if (e /= 0 .and. err == 0) then
      err = e
      h5_failed = what
    end if
  end subroutine fail_if

  subroutine h5_group(loc, name, gid, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(hid_t), intent(out) :: gid
    integer, intent(inout) :: err
    integer :: e
    gid = -1
    if (err /= 0) return
    call h5gcreate_f(loc, name, gid, e)
    call fail_if(e, 'group /'//name, err)
  end subroutine h5_group

  subroutine h5_open_group(loc, name, gid, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(hid_t), intent(out) :: gid
    integer, intent(inout) :: err
    integer :: e
    gid = -1
    if (err /= 0) return
    call h5gopen_f(loc, name, gid, e)
    call fail_if(e, 'group /'//name//' (missing?)', err)
  end subroutine h5_open_group

  subroutine h5_close_group(gid, err)
    integer(hid_t), intent(in) :: gid
    integer, intent(inout) :: err
    integer :: e
    if (gid < 0) return
    call h5gclose_f(gid, e)
    call fail_if(e, 'closing a group', err)
  end subroutine h5_close_group

  !> A second name `alias` for the object `target` in the same group (an HDF5 hard link:
  !> one dataset, two names; h5py's `g[alias] = g[target]`).
  subroutine h5_link(loc, target, alias, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: target, alias
    integer, intent(inout) :: err
    integer :: e
    if (err /= 0) return
    call h5lcreate_hard_f(loc, target, loc, alias, e)
    call fail_if(e, 'link '//alias//' -> '//target, err)
  end subroutine h5_link

  !> Does the link `name` (a path relative to loc) exist?
  logical function h5_exists(loc, name, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer, intent(inout) :: err
    integer :: e
    h5_exists = .false.
    if (err /= 0) return
    call h5lexists_f(loc, name, h5_exists, e)
    call fail_if(e, name, err)
  end function h5_exists

  ! ------------------------------------------------------------------ writing attributes
  !> Create and write one attribute: rank 0 (scalar) or 1 (n values).
  subroutine put_attr(loc, name, ftype, mtype, rank, n, buf, err)
    integer(hid_t), intent(in) :: loc, ftype, mtype
    character(len=*), intent(in) :: name
    integer, intent(in) :: rank, n
    type(c_ptr), intent(in) :: buf
    integer, intent(inout) :: err
    integer(hid_t) :: space, attr
    integer(hsize_t) :: dims(1)
    integer :: e, e2
    if (err /= 0) return
    dims(1) = int(n, hsize_t)
    if (rank == 0) then
      call h5screate_f(H5S_SCALAR_F, space, e)
    else
      call h5screate_simple_f(1, dims, space, e)
    end if
    if (e == 0) then
      call h5acreate_f(loc, name, ftype, space, attr, e)
      if (e == 0) then
        call h5awrite_f(attr, mtype, buf, e)
        call h5aclose_f(attr, e2)
        if (e == 0) e = e2
      end if
      call h5sclose_f(space, e2)
      if (e == 0) e = e2
    end if
    call fail_if(e, 'attribute '//name, err)
  end subroutine put_attr

  subroutine attr_real(loc, name, value, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(in) :: value
    integer, intent(inout) :: err
    real(real64), target :: buf(1)
    buf(1) = value
    call put_attr(loc, name, H5T_IEEE_F64LE, h5kind_to_type(real64, H5_REAL_KIND), 0, 1, c_loc(buf), err)
  end subroutine attr_real

  subroutine attr_reals(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(in) :: values(:)
    integer, intent(inout) :: err
    real(real64), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))          ! a valid address even for an empty array
    buf(1:size(values)) = values
    call put_attr(loc, name, H5T_IEEE_F64LE, h5kind_to_type(real64, H5_REAL_KIND), 1, size(values), &
                  c_loc(buf), err)
  end subroutine attr_reals

  subroutine attr_int32(loc, name, value, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer, intent(in) :: value
    integer, intent(inout) :: err
    integer(int32), target :: buf(1)
    buf(1) = int(value, int32)
    call put_attr(loc, name, H5T_STD_I32LE, h5kind_to_type(int32, H5_INTEGER_KIND), 0, 1, c_loc(buf), err)
  end subroutine attr_int32

  subroutine attr_int32s(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer, intent(in) :: values(:)
    integer, intent(inout) :: err
    integer(int32), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = int(values, int32)
    call put_attr(loc, name, H5T_STD_I32LE, h5kind_to_type(int32, H5_INTEGER_KIND), 1, size(values), &
                  c_loc(buf), err)
  end subroutine attr_int32s

  !> Non-negative counts (given as int64) stored as uint32, as GADGET's NumPart_* arrays.
  subroutine attr_uint32s(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(in) :: values(:)
    integer, intent(inout) :: err
    integer(int64), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = values
    call put_attr(loc, name, H5T_STD_U32LE, h5kind_to_type(int64, H5_INTEGER_KIND), 1, size(values), &
                  c_loc(buf), err)
  end subroutine attr_uint32s

  subroutine attr_int64(loc, name, value, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(in) :: value
    integer, intent(inout) :: err
    integer(int64), target :: buf(1)
    buf(1) = value
    call put_attr(loc, name, H5T_STD_I64LE, h5kind_to_type(int64, H5_INTEGER_KIND), 0, 1, c_loc(buf), err)
  end subroutine attr_int64

  subroutine attr_int64s(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(in) :: values(:)
    integer, intent(inout) :: err
    integer(int64), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = values
    call put_attr(loc, name, H5T_STD_I64LE, h5kind_to_type(int64, H5_INTEGER_KIND), 1, size(values), &
                  c_loc(buf), err)
  end subroutine attr_int64s

  !> h5py's boolean: an enum over a native int8 with members FALSE = 0 and TRUE = 1.
  subroutine bool_type(t, err)
    integer(hid_t), intent(out) :: t
    integer, intent(inout) :: err
    integer(int8), target :: v_false, v_true
    integer :: e
    t = -1
    if (err /= 0) return
    v_false = 0_int8
    v_true = 1_int8
    call h5tenum_create_f(h5kind_to_type(int8, H5_INTEGER_KIND), t, e)
    if (e == 0) call h5tenum_insert_f(t, 'FALSE', c_loc(v_false), e)
    if (e == 0) call h5tenum_insert_f(t, 'TRUE', c_loc(v_true), e)
    call fail_if(e, 'the boolean type', err)
  end subroutine bool_type

  subroutine attr_bool(loc, name, value, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    logical, intent(in) :: value
    integer, intent(inout) :: err
    call attr_bools_rank(loc, name, [value], 0, err)
  end subroutine attr_bool

  subroutine attr_bools(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    logical, intent(in) :: values(:)
    integer, intent(inout) :: err
    call attr_bools_rank(loc, name, values, 1, err)
  end subroutine attr_bools

  subroutine attr_bools_rank(loc, name, values, rank, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    logical, intent(in) :: values(:)
    integer, intent(in) :: rank
    integer, intent(inout) :: err
    integer(int8), allocatable, target :: buf(:)
    integer(hid_t) :: t
    integer :: e
    if (err /= 0) return
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = merge(1_int8, 0_int8, values)
    call bool_type(t, err)
    call put_attr(loc, name, t, t, rank, size(values), c_loc(buf), err)
    if (t >= 0) then
      call h5tclose_f(t, e)
      call fail_if(e, 'the boolean type', err)
    end if
  end subroutine attr_bools_rank

  !> A fixed-length, null-padded ASCII string type of `n` bytes (HDF5 needs n >= 1).
  subroutine string_type(n, t, err)
    integer, intent(in) :: n
    integer(hid_t), intent(out) :: t
    integer, intent(inout) :: err
    integer :: e
    t = -1
    if (err /= 0) return
    call h5tcopy_f(H5T_C_S1, t, e)
    if (e == 0) call h5tset_size_f(t, int(max(1, n), size_t), e)
    if (e == 0) call h5tset_strpad_f(t, H5T_STR_NULLPAD_F, e)
    if (e == 0) call h5tset_cset_f(t, H5T_CSET_ASCII_F, e)
    call fail_if(e, 'a string type', err)
  end subroutine string_type

  !> A scalar string attribute (trailing blanks are not stored).
  subroutine attr_string(loc, name, value, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name, value
    integer, intent(inout) :: err
    character(len=len(value)) :: one(1)
    one(1) = value
    call attr_strings_rank(loc, name, one, 0, err)
  end subroutine attr_string

  !> A one-dimensional string attribute; elements are null-padded to the longest one.
  subroutine attr_strings(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name, values(:)
    integer, intent(inout) :: err
    call attr_strings_rank(loc, name, values, 1, err)
  end subroutine attr_strings

  subroutine attr_strings_rank(loc, name, values, rank, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name, values(:)
    integer, intent(in) :: rank
    integer, intent(inout) :: err
    character(kind=c_char, len=1), allocatable, target :: buf(:)
    integer(hid_t) :: t
    integer :: width, k, c, e, lk
    if (err /= 0) return
    width = 1
    do k = 1, size(values)
      width = max(width, len_trim(values(k)))
    end do
    allocate(buf(max(1, width*size(values))))
    buf = c_null_char
    do k = 1, size(values)
      lk = len_trim(values(k))
      do c = 1, lk
        buf((k - 1)*width + c) = values(k)(c:c)
      end do
    end do
    call string_type(width, t, err)
    call put_attr(loc, name, t, t, rank, size(values), c_loc(buf), err)
    if (t >= 0) then
      call h5tclose_f(t, e)
      call fail_if(e, 'a string type', err)
    end if
  end subroutine attr_strings_rank

  ! ------------------------------------------------------------------ writing datasets
  subroutine put_dset(loc, name, ftype, mtype, dims, buf, dset, err)
    integer(hid_t), intent(in) :: loc, ftype, mtype
    character(len=*), intent(in) :: name
    integer(hsize_t), intent(in) :: dims(:)
    type(c_ptr), intent(in) :: buf
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    integer(hid_t) :: space
    integer :: e, e2
    dset = -1
    if (err /= 0) return
    call h5screate_simple_f(size(dims), dims, space, e)
    if (e == 0) then
      call h5dcreate_f(loc, name, ftype, space, dset, e)
      if (e == 0) call h5dwrite_f(dset, mtype, buf, e)
      call h5sclose_f(space, e2)
      if (e == 0) e = e2
    end if
    call fail_if(e, 'dataset '//name, err)
  end subroutine put_dset

  !> A float64 dataset of n values; the open dataset is returned for its attributes.
  subroutine dset_reals(loc, name, values, dset, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(in) :: values(:)
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    real(real64), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = values
    call put_dset(loc, name, H5T_IEEE_F64LE, h5kind_to_type(real64, H5_REAL_KIND), &
                  [int(size(values), hsize_t)], c_loc(buf), dset, err)
  end subroutine dset_reals

  !> A float64 dataset from a Fortran (k, n) array: (n, k) as h5py sees it.
  subroutine dset_reals2(loc, name, values, dset, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(in) :: values(:, :)
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    real(real64), allocatable, target :: buf(:, :)
    allocate(buf(size(values, 1), max(1, size(values, 2))))
    buf(:, 1:size(values, 2)) = values
    call put_dset(loc, name, H5T_IEEE_F64LE, h5kind_to_type(real64, H5_REAL_KIND), &
                  [int(size(values, 1), hsize_t), int(size(values, 2), hsize_t)], c_loc(buf), dset, err)
  end subroutine dset_reals2

  !> A float64 dataset from a Fortran (a, b, n) array: (n, b, a) as h5py sees it (for a
  !> symmetric tensor per particle, the same as (n, a, b)).
  subroutine dset_reals3(loc, name, values, dset, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(in) :: values(:, :, :)
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    real(real64), allocatable, target :: buf(:, :, :)
    allocate(buf(size(values, 1), size(values, 2), max(1, size(values, 3))))
    buf(:, :, 1:size(values, 3)) = values
    call put_dset(loc, name, H5T_IEEE_F64LE, h5kind_to_type(real64, H5_REAL_KIND), &
                  [int(size(values, 1), hsize_t), int(size(values, 2), hsize_t), int(size(values, 3), hsize_t)], &
                  c_loc(buf), dset, err)
  end subroutine dset_reals3

  !> Particle ids (int64 in memory, never negative) stored as uint64.
  subroutine dset_ids(loc, name, values, dset, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(in) :: values(:)
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    integer(int64), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = values
    call put_dset(loc, name, H5T_STD_U64LE, h5kind_to_type(int64, H5_INTEGER_KIND), &
                  [int(size(values), hsize_t)], c_loc(buf), dset, err)
  end subroutine dset_ids

  !> An int32 dataset of n values (the time bins).
  subroutine dset_int32s(loc, name, values, dset, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer, intent(in) :: values(:)
    integer(hid_t), intent(out) :: dset
    integer, intent(inout) :: err
    integer(int32), allocatable, target :: buf(:)
    allocate(buf(max(1, size(values))))
    buf(1:size(values)) = int(values, int32)
    call put_dset(loc, name, H5T_STD_I32LE, h5kind_to_type(int32, H5_INTEGER_KIND), &
                  [int(size(values), hsize_t)], c_loc(buf), dset, err)
  end subroutine dset_int32s

  subroutine dset_close(dset, err)
    integer(hid_t), intent(in) :: dset
    integer, intent(inout) :: err
    integer :: e
    if (dset < 0) return
    call h5dclose_f(dset, e)
    call fail_if(e, 'closing a dataset', err)
  end subroutine dset_close

  ! ------------------------------------------------------------------ reading
  !> Read an attribute of exactly size(values) elements (a scalar counts as one).
  subroutine get_attr(loc, name, mtype, n, buf, err)
    integer(hid_t), intent(in) :: loc, mtype
    character(len=*), intent(in) :: name
    integer, intent(in) :: n
    type(c_ptr), intent(in) :: buf
    integer, intent(inout) :: err
    integer(hid_t) :: attr, space
    integer(hsize_t) :: npoints
    type(c_ptr) :: ptr
    integer :: e, e2
    if (err /= 0) return
    call h5aopen_f(loc, name, attr, e)
    if (e /= 0) then
      call fail_if(e, 'attribute '//name//' (missing?)', err)
      return
    end if
    call h5aget_space_f(attr, space, e)
    if (e == 0) then
      call h5sget_simple_extent_npoints_f(space, npoints, e)
      call h5sclose_f(space, e2)
      if (e == 0 .and. npoints /= int(n, hsize_t)) then
        call h5aclose_f(attr, e2)
        call fail_if(-1, 'attribute '//name//' (wrong number of values)', err)
        return
      end if
    end if
    ptr = buf
    if (e == 0) call h5aread_f(attr, mtype, ptr, e)
    call h5aclose_f(attr, e2)
    if (e == 0) e = e2
    call fail_if(e, 'attribute '//name, err)
  end subroutine get_attr

  subroutine read_attr_reals(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(out), target :: values(:)
    integer, intent(inout) :: err
    values = 0.0_real64
    call get_attr(loc, name, h5kind_to_type(real64, H5_REAL_KIND), size(values), c_loc(values), err)
  end subroutine read_attr_reals

  !> Integer attributes of any integer type, converted to int64 by HDF5.
  subroutine read_attr_int64s(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(out), target :: values(:)
    integer, intent(inout) :: err
    values = 0
    call get_attr(loc, name, h5kind_to_type(int64, H5_INTEGER_KIND), size(values), c_loc(values), err)
  end subroutine read_attr_int64s

  !> The shape of a dataset in Fortran order (h5py's (n, 3) is (3, n) here); rank <= 3.
  subroutine read_dset_shape(loc, name, rank, dims, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer, intent(out) :: rank
    integer(hsize_t), intent(out) :: dims(3)
    integer, intent(inout) :: err
    integer(hid_t) :: dset, space
    integer(hsize_t) :: maxdims(3)
    integer :: e, e2
    rank = 0
    dims = 0
    if (err /= 0) return
    call h5dopen_f(loc, name, dset, e)
    if (e /= 0) then
      call fail_if(e, 'dataset '//name//' (missing?)', err)
      return
    end if
    call h5dget_space_f(dset, space, e)
    if (e == 0) then
      call h5sget_simple_extent_ndims_f(space, rank, e)
      if (e == 0 .and. (rank < 0 .or. rank > 3)) e = -1
      if (e == 0 .and. rank > 0) call h5sget_simple_extent_dims_f(space, dims(1:rank), maxdims(1:rank), e)
      if (e > 0) e = 0              ! h5sget_simple_extent_dims_f returns the rank on success
      call h5sclose_f(space, e2)
    end if
    call h5dclose_f(dset, e2)
    call fail_if(e, 'dataset '//name, err)
  end subroutine read_dset_shape

  subroutine get_dset(loc, name, mtype, buf, err)
    integer(hid_t), intent(in) :: loc, mtype
    character(len=*), intent(in) :: name
    type(c_ptr), intent(in) :: buf
    integer, intent(inout) :: err
    integer(hid_t) :: dset
    type(c_ptr) :: ptr
    integer :: e, e2
    if (err /= 0) return
    ptr = buf
    call h5dopen_f(loc, name, dset, e)
    if (e == 0) then
      call h5dread_f(dset, mtype, ptr, e)
      call h5dclose_f(dset, e2)
      if (e == 0) e = e2
    end if
    call fail_if(e, 'dataset '//name, err)
  end subroutine get_dset

  !> Read a whole float64 dataset into `values` (the caller checked the shape).
  subroutine read_dset_reals(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(inout), target, contiguous :: values(:)
    integer, intent(inout) :: err
    call get_dset(loc, name, h5kind_to_type(real64, H5_REAL_KIND), c_loc(values), err)
  end subroutine read_dset_reals

  !> Read a whole (n, k) float64 dataset into a Fortran (k, n) array.
  subroutine read_dset_reals2(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(inout), target, contiguous :: values(:, :)
    integer, intent(inout) :: err
    call get_dset(loc, name, h5kind_to_type(real64, H5_REAL_KIND), c_loc(values), err)
  end subroutine read_dset_reals2

  subroutine read_dset_reals3(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(real64), intent(inout), target, contiguous :: values(:, :, :)
    integer, intent(inout) :: err
    call get_dset(loc, name, h5kind_to_type(real64, H5_REAL_KIND), c_loc(values), err)
  end subroutine read_dset_reals3

  subroutine read_dset_int64s(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(int64), intent(inout), target, contiguous :: values(:)
    integer, intent(inout) :: err
    call get_dset(loc, name, h5kind_to_type(int64, H5_INTEGER_KIND), c_loc(values), err)
  end subroutine read_dset_int64s
end module asph_h5
