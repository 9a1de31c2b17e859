/* The Arduino IDE builds this folder as a sketch: main_avr.c has its own main(), so the
 * Arduino core's setup() and loop() are not used. Everything is in the .c files. */
