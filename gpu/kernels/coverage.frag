// The coverage pass: a covered pixel's ray is one to cast (colour writes are off).
void main() { gl_FragDepth = SC_DEPTH_CREATING; }
