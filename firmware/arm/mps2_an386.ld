/* QEMU mps2-an386 (Cortex-M4, FPU): 4 MiB ZBT SSRAM1 at 0 holds the image (the vector table
 * first), 4 MiB SSRAM2/3 at 0x20000000 the data and the stack. */
MEMORY
{
  FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
_stack_size = 8K;
ENTRY(Reset_Handler)
SECTIONS
{
  .text : {
    KEEP(*(.vectors))
    *(.text*) *(.rodata*)
    . = ALIGN(4);
  } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _data_load = LOADADDR(.data);
  .data : { _data_start = .; *(.data*) . = ALIGN(4); _data_end = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _bss_start = .; *(.bss*) *(COMMON) . = ALIGN(4); _bss_end = .; } > RAM
  .stack (NOLOAD) : { . = ALIGN(8); . += _stack_size; _stack_top = .; } > RAM
}
